//! Runs 2000 evaluations of M and F for profiling (`valgrind --tool=callgrind`).
use gvs_core::dynamics::{assemble, Workspace};
use gvs_core::WhipModel;

fn main() {
    let model = WhipModel::whip20();
    let n = model.ndof();
    let q: Vec<f64> = (0..n).map(|i| 0.3 * ((i * 7 % 5) as f64 - 2.0)).collect();
    let qd: Vec<f64> = (0..n).map(|i| 2.0 * ((i * 3 % 7) as f64 - 3.0)).collect();
    let mut ws = Workspace::<f64>::new(&model);
    let mut acc = 0.0;
    for _ in 0..2000 {
        assemble(&model, &mut ws, &q, &qd);
        acc += ws.force[3];
    }
    println!("{acc}");
}
