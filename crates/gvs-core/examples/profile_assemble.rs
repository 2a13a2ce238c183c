//! Runs 2000 evaluations of M and F (or as many as the first argument says) for profiling:
//! `valgrind --tool=callgrind` counts instructions, `perf stat` cycles.
use gvs_core::dynamics::{assemble, Workspace};
use gvs_core::WhipModel;

fn main() {
    let model = WhipModel::whip20();
    let n = model.ndof();
    let q: Vec<f64> = (0..n).map(|i| 0.3 * ((i * 7 % 5) as f64 - 2.0)).collect();
    let qd: Vec<f64> = (0..n).map(|i| 2.0 * ((i * 3 % 7) as f64 - 3.0)).collect();
    let mut ws = Workspace::<f64>::new(&model);
    let evaluations: usize = std::env::args().nth(1).map_or(2000, |a| a.parse().expect("a number of evaluations"));
    let mut acc = 0.0;
    for _ in 0..evaluations {
        assemble(&model, &mut ws, &q, &qd);
        acc += ws.force[3];
    }
    println!("{acc}");
}
