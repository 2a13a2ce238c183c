//! Rollouts with 8 forward-mode tangents, for profiling (`valgrind --tool=callgrind`, `perf
//! record`): 0.1 s (or as many 1 ms steps as the first argument says) of a batch of 1 θ (or as
//! many as the second argument says) on the kernels the third argument names (`auto`, `batch`
//! or `generic`), on one thread (or as many as the fourth argument says).
use gvs_core::batch::{rollout_jacobian_theta_on, Kernels};
use gvs_core::ropes::SampleModels;
use gvs_core::WhipModel;

fn main() {
    let model = WhipModel::whip20();
    let arg = |i: usize| std::env::args().nth(i);
    let steps: usize = arg(1).map_or(100, |a| a.parse().expect("a number of steps"));
    let batch: usize = arg(2).map_or(1, |a| a.parse().expect("a batch size"));
    let kernels = Kernels::from_name("kernels", &arg(3).unwrap_or("auto".into())).expect("auto, batch or generic");
    let threads: usize = arg(4).map_or(1, |a| a.parse().expect("a number of threads"));
    let first = [0.8, -1.2, 2.0, 0.4, -0.3, 0.2, -0.9, 0.5];
    let theta: Vec<f64> = (0..batch * 8).map(|i| first[i % 8] * (1.0 - 0.05 * (i / 8) as f64)).collect();
    let j = rollout_jacobian_theta_on(kernels, &SampleModels::shared(&model), &theta, 4, 1e-3, steps, Some(threads)).unwrap();
    println!("{:?}", &j.jac[..3]);
}
