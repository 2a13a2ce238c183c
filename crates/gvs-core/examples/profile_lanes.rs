//! Runs a batch of θ rollouts (64, or as many as the first argument says) on one thread on the
//! kernels the second argument names (`batch` or `generic`), for `perf record`.
use gvs_core::batch::{simulate_theta_on, Kernels};
use gvs_core::ropes::SampleModels;
use gvs_core::{RolloutOptions, WhipModel};

fn main() {
    let model = WhipModel::whip20();
    let batch: usize = std::env::args().nth(1).map_or(64, |a| a.parse().expect("a batch size"));
    let kernels = Kernels::from_name("kernels", &std::env::args().nth(2).unwrap_or("batch".into())).expect("batch or generic");
    let theta: Vec<f64> = (0..batch * 8).map(|i| 1.2 * (((i * 7919) % 1000) as f64 / 500.0 - 1.0)).collect();
    let opts = RolloutOptions::new(1e-3, 0.5, 10).unwrap();
    let out = simulate_theta_on(kernels, &SampleModels::shared(&model), &theta, 4, opts, Some(1)).unwrap();
    println!("{}", out.q[out.q.len() - 1]);
}
