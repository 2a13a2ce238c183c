//! One 0.1 s rollout (or as many 1 ms steps as the first argument says) with 8 forward-mode
//! tangents, for profiling (`valgrind --tool=callgrind`, `perf record`).
use gvs_core::batch::rollout_jacobian_theta;
use gvs_core::WhipModel;

fn main() {
    let model = WhipModel::whip20();
    let theta = [0.8, -1.2, 2.0, 0.4, -0.3, 0.2, -0.9, 0.5];
    let j = rollout_jacobian_theta(&model, &theta, 4, 1e-3, std::env::args().nth(1).map_or(100, |a| a.parse().expect("a number of steps")), Some(1)).unwrap();
    println!("{:?}", &j.jac[..3]);
}
