//! The model: a serialisable description ([`ModelDescription`], JSON) and the immutable,
//! precomputed [`WhipModel`] built from it (pinocchio's `Model`; the scratch lives in
//! [`crate::dynamics::Workspace`]).
//!
//! # The whip20 system (the benchmark default)
//!
//! - Joint 1: revolute about world z at the origin; link 1: aluminium cylinder (ρ 2700 kg/m³,
//!   radius 2 cm), 0.3 m along its local x.
//! - Joint 2: revolute about local y at the tip of link 1; link 2: same section, 0.4 m.
//! - Rope: fixed at the tip of link 2, rotated so that at `q = 0` its local x points along world
//!   −z (it hangs straight down). 1 m, radius 1 cm, ρ 1100 kg/m³, E 1 MPa, ν 0.5, Kelvin–Voigt
//!   η 1e3 Pa·s. Kirchhoff rod (`ξ* = [0,0,0,1,0,0]`), bending strains only, Legendre degrees
//!   0..8 each: 18 coordinates. Generalised coordinates `Q = [q1, q2, rope (18)]`, 20 in all.
//!
//! All units SI. Twists, strains and wrenches are `[ω; v]` (angular first).

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::basis::{gauss_legendre, strain_row, LegendreBasis};
use crate::error::{Error, Result};
use crate::lie::{exp_so3, Se3};

/// One revolute joint and the rigid link it drives (a uniform solid cylinder along local x).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JointDescription {
    /// Rotation axis in the joint's parent frame (normalised on load).
    pub axis: [f64; 3],
    /// Link length along local x \[m\].
    pub link_length: f64,
    /// Link radius \[m\].
    pub link_radius: f64,
    /// Link density [kg/m³].
    pub link_density: f64,
}

impl Default for JointDescription {
    fn default() -> Self {
        JointDescription { axis: [0.0, 0.0, 1.0], link_length: 0.3, link_radius: 0.02, link_density: 2700.0 }
    }
}

/// The rope: a Cosserat rod with a Legendre strain basis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RopeDescription {
    /// Length `L` \[m\].
    pub length: f64,
    /// Cross-section radius \[m\].
    pub radius: f64,
    /// Density [kg/m³].
    pub density: f64,
    /// Young's modulus `E` \[Pa\].
    pub youngs_modulus: f64,
    /// Poisson ratio `ν`; shear modulus `G = E / (2 (1 + ν))`.
    pub poisson_ratio: f64,
    /// Kelvin–Voigt damping `η` [Pa·s]; the damping matrix uses `η·diag(J, 3I, 3I, 3A, A, A)`.
    pub damping: f64,
    /// Active strains among `torsion, bend_y, bend_z, stretch, shear_y, shear_z`, in basis order.
    /// The inactive ones stay at the reference strain `ξ* = [0,0,0,1,0,0]`.
    pub strains: Vec<String>,
    /// Highest Legendre degree per strain: one number for all, or one per entry of `strains`.
    pub order: Order,
    /// Number of Gauss–Legendre integration points for the mass, forces and stiffness. The
    /// kinematics takes one 4th-order Magnus step between consecutive points (and to both ends).
    pub points: usize,
    /// Number of evenly spaced material points reported along the rope (`X = 0 … 1`, the last is
    /// the tip). Their poses use their own Magnus grid (`output_substeps` steps per gap), so they
    /// do not move when `points` changes.
    pub output_points: usize,
    /// Magnus steps between consecutive output points.
    pub output_substeps: usize,
}

/// A Legendre order: one for every strain, or one per strain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Order {
    /// The same highest degree for every strain.
    All(usize),
    /// One highest degree per entry of `strains`.
    PerStrain(Vec<usize>),
}

impl Default for RopeDescription {
    fn default() -> Self {
        RopeDescription {
            length: 1.0,
            radius: 0.01,
            density: 1100.0,
            youngs_modulus: 1e6,
            poisson_ratio: 0.5,
            damping: 1e3,
            strains: vec!["bend_y".into(), "bend_z".into()],
            order: Order::All(8),
            points: DEFAULT_POINTS,
            output_points: 21,
            output_substeps: 1,
        }
    }
}

/// Default number of rope integration points, settled by `python -m didp.bench wellposed`
/// (see the README).
pub const DEFAULT_POINTS: usize = 24;

/// How the joints are driven when their motion is prescribed by θ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuationDescription {
    /// Bandwidth `ω_f` [rad/s] of the critically damped third-order filter `ω_f³ / (s + ω_f)³`
    /// that turns θ's piecewise-constant set points into joint paths.
    pub filter_bandwidth: f64,
}

impl Default for ActuationDescription {
    fn default() -> Self {
        ActuationDescription { filter_bandwidth: DEFAULT_FILTER_BANDWIDTH }
    }
}

/// Default `ω_f` [rad/s], settled by `python -m didp.bench wellposed` (see the README).
pub const DEFAULT_FILTER_BANDWIDTH: f64 = 10.0;

/// When a rollout counts as diverged (besides any non-finite value).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsDescription {
    /// Largest allowed |rope coordinate| (dimensionless curvature × L for bending).
    pub max_abs_q: f64,
    /// Largest allowed |rope coordinate rate| [1/s].
    pub max_abs_qd: f64,
}

impl Default for LimitsDescription {
    fn default() -> Self {
        LimitsDescription { max_abs_q: 500.0, max_abs_qd: 1e5 }
    }
}

/// Every physical and numerical parameter of the system, JSON-serialisable. Missing keys take the
/// benchmark defaults; unknown keys are an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelDescription {
    /// A label.
    pub name: String,
    /// Gravity acceleration in the world frame [m/s²].
    pub gravity: [f64; 3],
    /// The arm, base to tip: each revolute joint with the link it drives.
    pub joints: Vec<JointDescription>,
    /// The rope at the tip of the last link.
    pub rope: RopeDescription,
    /// Prescribed-joint actuation.
    pub actuation: ActuationDescription,
    /// Divergence detection.
    pub limits: LimitsDescription,
}

impl Default for ModelDescription {
    fn default() -> Self {
        ModelDescription {
            name: "whip20".into(),
            gravity: [0.0, 0.0, -9.81],
            joints: vec![
                JointDescription::default(),
                JointDescription { axis: [0.0, 1.0, 0.0], link_length: 0.4, ..JointDescription::default() },
            ],
            rope: RopeDescription::default(),
            actuation: ActuationDescription::default(),
            limits: LimitsDescription::default(),
        }
    }
}

impl ModelDescription {
    /// Parses JSON (missing keys → defaults, unknown keys → error naming the key).
    pub fn from_json(s: &str) -> Result<Self> {
        serde_json::from_str(s).map_err(|e| Error::InvalidModel(e.to_string()))
    }

    /// Canonical JSON (fixed key order, every key present).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a ModelDescription always serialises")
    }
}

/// A rigid link, seen from its joint: the centre of mass sits `length / 2` along local x.
#[derive(Debug, Clone, PartialEq)]
pub struct RigidLink {
    /// Length \[m\].
    pub length: f64,
    /// Mass \[kg\].
    pub mass: f64,
    /// Spatial inertia at the centre of mass, diagonal in [ω; v] order:
    /// `(Ixx, Iyy, Izz, m, m, m)` [kg·m², kg].
    pub inertia: [f64; 6],
    /// Its entrywise square root (the mass matrix is a Gram matrix of `√M_p J`).
    pub sqrt_inertia: [f64; 6],
}

/// One Magnus step of the rope kinematics, from `X_a` to `X_b` (4th order, two Zanna points).
#[derive(Debug, Clone, PartialEq)]
pub struct MagnusStep {
    /// Physical length `H = (X_b − X_a) L` \[m\].
    pub h: f64,
    /// `Φ` at the first Zanna point `X_a + (1/2 − √3/6)(X_b − X_a)`, one value per column.
    pub phi1: Vec<f64>,
    /// `Φ` at the second Zanna point `X_a + (1/2 + √3/6)(X_b − X_a)`.
    pub phi2: Vec<f64>,
    /// Quadrature length weight `W L` \[m\] of the mass point at `X_b` (0: not a mass point).
    pub weight: f64,
    /// `Φ(X_b)` (used by the stiffness and damping sums; empty when `weight` is 0).
    pub phi_end: Vec<f64>,
    /// `√` of the diagonal spatial inertia `W L ρ (J, I, I, A, A, A)` of the mass point at `X_b`.
    pub sqrt_inertia: [f64; 6],
    /// `Φ₁`, `Φ₂` of each strain group laid out on the padded columns of a Jacobian row (joints
    /// first), for the column kernels of the walk.
    pub spread: Vec<GroupSpread>,
}

/// One strain group's `Φ₁`, `Φ₂` on the [`crate::gram::CHUNK`]-column chunks of a Jacobian row
/// (row stride [`crate::gram::padded_width`]`(n)`, the joints' columns first) that hold its
/// columns, zero on every other column of those chunks.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupSpread {
    /// The chunks covered: columns `chunks.start · CHUNK .. chunks.end · CHUNK`.
    pub chunks: std::ops::Range<usize>,
    /// `Φ₁` on those columns.
    pub phi1: Vec<f64>,
    /// `Φ₂` on those columns.
    pub phi2: Vec<f64>,
}

impl GroupSpread {
    /// The spreads of every group of `basis` for a step with `phi1`, `phi2`, when the rope's
    /// columns start at `col0`.
    fn of_step(basis: &LegendreBasis, col0: usize, phi1: &[f64], phi2: &[f64]) -> Vec<Self> {
        use crate::gram::CHUNK;
        basis
            .groups
            .iter()
            .map(|g| {
                let chunks = (col0 + g.cols.start) / CHUNK..(col0 + g.cols.end).div_ceil(CHUNK);
                let first = chunks.start * CHUNK;
                let width = chunks.len() * CHUNK;
                let spread = |phi: &[f64]| {
                    let mut out = vec![0.0; width];
                    for c in g.cols.clone() {
                        out[col0 + c - first] = phi[c];
                    }
                    out
                };
                GroupSpread { chunks, phi1: spread(phi1), phi2: spread(phi2) }
            })
            .collect()
    }
}

/// The rope, precomputed.
#[derive(Debug, Clone, PartialEq)]
pub struct RopeModel {
    /// Length \[m\].
    pub length: f64,
    /// The strain basis.
    pub basis: LegendreBasis,
    /// Reference strain `ξ*` (straight, unstretched: `[0,0,0,1,0,0]`).
    pub xi_star: [f64; 6],
    /// Mass per unit length, diagonal `ρ (J, I, I, A, A, A)` [kg·m, kg/m].
    pub mass_density: [f64; 6],
    /// Magnus steps of the dynamics grid: `X = 0 → Gauss points → 1`.
    pub steps: Vec<MagnusStep>,
    /// Magnus steps of the output grid (`output_substeps` per gap between output points).
    pub output_steps: Vec<MagnusStep>,
    /// Output points: material coordinate of each, and the index of the output step that ends
    /// at it (`None` for `X = 0`, the attachment).
    pub output_x: Vec<f64>,
    /// Stiffness `K = Σ_p W_p Φ_pᵀ Es Φ_p` (n × n, row-major).
    pub stiffness: Vec<f64>,
    /// Damping `D = Σ_p W_p Φ_pᵀ Gs Φ_p` (n × n, row-major).
    pub damping: Vec<f64>,
}

/// One revolute joint with its link, precomputed.
#[derive(Debug, Clone, PartialEq)]
pub struct JointModel {
    /// Unit axis in the parent frame.
    pub axis: Vector3<f64>,
    /// The link it drives.
    pub link: RigidLink,
}

/// The immutable, precomputed model. Cheap to share between threads (`Sync`).
#[derive(Debug, Clone, PartialEq)]
pub struct WhipModel {
    /// The description it was built from.
    pub description: ModelDescription,
    /// Gravity [m/s²], world frame.
    pub gravity: Vector3<f64>,
    /// The arm joints, base to tip.
    pub joints: Vec<JointModel>,
    /// Fixed pose of the rope base in the frame of the last link's tip.
    pub rope_attachment: Se3<f64>,
    /// The rope.
    pub rope: RopeModel,
}

fn positive(what: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Error::InvalidModel(format!("{what}: expected a finite positive number, got {v}")))
    }
}

impl WhipModel {
    /// The benchmark default (whip20).
    pub fn whip20() -> Self {
        Self::new(ModelDescription::default()).expect("the default model is valid")
    }

    /// Builds and validates a model.
    pub fn new(description: ModelDescription) -> Result<Self> {
        let d = &description;
        if !d.gravity.iter().all(|g| g.is_finite()) {
            return Err(Error::InvalidModel(format!("gravity: expected 3 finite numbers, got {:?}", d.gravity)));
        }
        if d.joints.is_empty() {
            return Err(Error::InvalidModel("joints: expected at least one joint, got none".into()));
        }
        let mut joints = Vec::with_capacity(d.joints.len());
        for (i, j) in d.joints.iter().enumerate() {
            let axis = Vector3::from(j.axis);
            let n = axis.norm();
            if !(n.is_finite() && n > 0.0) {
                return Err(Error::InvalidModel(format!("joints[{i}].axis: expected a non-zero finite vector, got {:?}", j.axis)));
            }
            positive(&format!("joints[{i}].link_length"), j.link_length)?;
            positive(&format!("joints[{i}].link_radius"), j.link_radius)?;
            positive(&format!("joints[{i}].link_density"), j.link_density)?;
            let (l, r) = (j.link_length, j.link_radius);
            let m = j.link_density * std::f64::consts::PI * r * r * l;
            let ixx = 0.5 * m * r * r;
            let iyy = m * (3.0 * r * r + l * l) / 12.0;
            joints.push(JointModel {
                axis: axis / n,
                link: RigidLink { length: l, mass: m, inertia: [ixx, iyy, iyy, m, m, m], sqrt_inertia: [ixx, iyy, iyy, m, m, m].map(f64::sqrt) },
            });
        }
        let rope = build_rope(&d.rope, joints.len())?;
        for (what, v) in [("limits.max_abs_q", d.limits.max_abs_q), ("limits.max_abs_qd", d.limits.max_abs_qd)] {
            positive(what, v)?;
        }
        positive("actuation.filter_bandwidth", d.actuation.filter_bandwidth)?;

        // Hang the rope straight down at q = 0: its local x must map to world −z. At q = 0 each
        // joint is the identity, so the tip rotation of the arm is the identity and the
        // attachment is R_y(π/2) (x → −z, y → y, z → x).
        let rope_attachment = Se3 {
            r: exp_so3(&Vector3::new(0.0, std::f64::consts::FRAC_PI_2, 0.0)),
            p: Vector3::zeros(),
        };
        Ok(WhipModel {
            gravity: Vector3::from(d.gravity),
            joints,
            rope_attachment,
            rope,
            description,
        })
    }

    /// Parses and builds a model from JSON.
    pub fn from_json(s: &str) -> Result<Self> {
        Self::new(ModelDescription::from_json(s)?)
    }

    /// Number of arm joints (2 for whip20).
    pub fn n_joints(&self) -> usize {
        self.joints.len()
    }

    /// Number of rope coordinates (18 for whip20).
    pub fn n_rope(&self) -> usize {
        self.rope.basis.dof()
    }

    /// Number of generalised coordinates: joints then rope (20 for whip20).
    pub fn ndof(&self) -> usize {
        self.n_joints() + self.n_rope()
    }

    /// Number of reported material points along the rope (21 for whip20).
    pub fn n_points(&self) -> usize {
        self.rope.output_x.len()
    }

    /// Rotation of the rope base in the world at `q = 0` (used by tests and visualisation).
    pub fn rope_base_rotation_at_rest(&self) -> Matrix3<f64> {
        self.rope_attachment.r
    }
}

/// Zanna points of one Magnus step, as fractions of the step.
const ZANNA: [f64; 2] = [0.5 - 0.288_675_134_594_812_9, 0.5 + 0.288_675_134_594_812_9];

/// The Magnus steps between consecutive points `xs`; the rope's Jacobian columns start at `col0`.
fn magnus_steps(basis: &LegendreBasis, col0: usize, mass_density: &[f64; 6], length: f64, xs: &[f64], weights: &[f64]) -> Vec<MagnusStep> {
    xs.windows(2)
        .zip(weights.iter().skip(1))
        .map(|(x, &w)| {
            let (a, b) = (x[0], x[1]);
            let (phi1, phi2) = (basis.eval(a + ZANNA[0] * (b - a)), basis.eval(a + ZANNA[1] * (b - a)));
            MagnusStep {
                h: (b - a) * length,
                spread: GroupSpread::of_step(basis, col0, &phi1, &phi2),
                phi1,
                phi2,
                weight: w * length,
                phi_end: if w > 0.0 { basis.eval(b) } else { Vec::new() },
                sqrt_inertia: mass_density.map(|m| (m * w * length).sqrt()),
            }
        })
        .collect()
}

/// The rope, whose Jacobian columns start at `col0` (after the joints').
fn build_rope(d: &RopeDescription, col0: usize) -> Result<RopeModel> {
    for (what, v) in [
        ("rope.length", d.length),
        ("rope.radius", d.radius),
        ("rope.density", d.density),
        ("rope.youngs_modulus", d.youngs_modulus),
    ] {
        positive(what, v)?;
    }
    if !(d.poisson_ratio.is_finite() && d.poisson_ratio > -1.0 && d.poisson_ratio < 0.5 + 1e-12) {
        return Err(Error::InvalidModel(format!("rope.poisson_ratio: expected a number in (-1, 0.5], got {}", d.poisson_ratio)));
    }
    if !(d.damping.is_finite() && d.damping >= 0.0) {
        return Err(Error::InvalidModel(format!("rope.damping: expected a finite number ≥ 0, got {}", d.damping)));
    }
    if d.strains.is_empty() {
        return Err(Error::InvalidModel("rope.strains: expected at least one strain, got none".into()));
    }
    let rows = d.strains.iter().map(|s| strain_row(s)).collect::<Result<Vec<_>>>()?;
    for (i, r) in rows.iter().enumerate() {
        if rows[..i].contains(r) {
            return Err(Error::InvalidModel(format!("rope.strains: expected distinct names, got {:?} twice", d.strains[i])));
        }
    }
    let orders = match &d.order {
        Order::All(o) => vec![*o; rows.len()],
        Order::PerStrain(v) if v.len() == rows.len() => v.clone(),
        Order::PerStrain(v) => {
            return Err(Error::InvalidModel(format!(
                "rope.order: expected one number or {} numbers (one per strain), got {} numbers",
                rows.len(),
                v.len()
            )))
        }
    };
    if let Some(o) = orders.iter().find(|&&o| o > 20) {
        return Err(Error::InvalidModel(format!("rope.order: expected degrees ≤ 20, got {o}")));
    }
    if d.points < 1 || d.points > 256 {
        return Err(Error::InvalidModel(format!("rope.points: expected 1..=256 integration points, got {}", d.points)));
    }
    if d.output_points < 2 || d.output_points > 1001 {
        return Err(Error::InvalidModel(format!("rope.output_points: expected 2..=1001, got {}", d.output_points)));
    }
    if d.output_substeps < 1 || d.output_substeps > 4096 {
        return Err(Error::InvalidModel(format!("rope.output_substeps: expected 1..=4096, got {}", d.output_substeps)));
    }

    let l = d.length;
    let basis = LegendreBasis::new(&rows, &orders, l);
    // Cross-section (MEG.m): A = πr², I = πr⁴/4, J = 2I; [ω; v] order.
    let r = d.radius;
    let area = std::f64::consts::PI * r * r;
    let i2 = std::f64::consts::PI * r.powi(4) / 4.0;
    let j = 2.0 * i2;
    let e = d.youngs_modulus;
    let g = e / (2.0 * (1.0 + d.poisson_ratio));
    let mass_density = [d.density * j, d.density * i2, d.density * i2, d.density * area, d.density * area, d.density * area];
    let es = [g * j, e * i2, e * i2, e * area, g * area, g * area];
    let eta = d.damping;
    let gs = [eta * j, 3.0 * eta * i2, 3.0 * eta * i2, 3.0 * eta * area, eta * area, eta * area];

    let (gx, gw) = gauss_legendre(d.points);
    let mut xs = vec![0.0];
    xs.extend(&gx);
    xs.push(1.0);
    let mut ws = vec![0.0];
    ws.extend(&gw);
    ws.push(0.0);
    let steps = magnus_steps(&basis, col0, &mass_density, l, &xs, &ws);

    let n_out = d.output_points;
    let sub = d.output_substeps;
    let out_grid: Vec<f64> = (0..=(n_out - 1) * sub).map(|i| i as f64 / ((n_out - 1) * sub) as f64).collect();
    let output_steps = magnus_steps(&basis, col0, &mass_density, l, &out_grid, &vec![0.0; out_grid.len()]);
    let output_x = (0..n_out).map(|i| i as f64 / (n_out - 1) as f64).collect();

    let n = basis.dof();
    let mut stiffness = vec![0.0; n * n];
    let mut damping = vec![0.0; n * n];
    for s in steps.iter().filter(|s| s.weight > 0.0) {
        for (a, ca) in basis.columns.iter().enumerate() {
            for (b, cb) in basis.columns.iter().enumerate().skip(a) {
                if ca.row == cb.row {
                    let pp = s.weight * s.phi_end[a] * s.phi_end[b];
                    stiffness[a * n + b] += pp * es[ca.row];
                    damping[a * n + b] += pp * gs[ca.row];
                }
            }
        }
    }
    for a in 0..n {
        for b in 0..a {
            stiffness[a * n + b] = stiffness[b * n + a];
            damping[a * n + b] = damping[b * n + a];
        }
    }
    Ok(RopeModel {
        length: l,
        basis,
        xi_star: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0],
        mass_density,
        steps,
        output_steps,
        output_x,
        stiffness,
        damping,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_whip20() {
        let m = WhipModel::whip20();
        assert_eq!((m.n_joints(), m.n_rope(), m.ndof(), m.n_points()), (2, 18, 20, 21));
        // The rope base's local x points along world −z.
        let x = m.rope_base_rotation_at_rest() * Vector3::x();
        assert!((x - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-15);
    }

    #[test]
    fn group_spreads_place_each_groups_phi_on_its_jacobian_columns() {
        use crate::gram::{padded_width, CHUNK};
        for model in [WhipModel::whip20(), crate::testing::many_strains_model()] {
            let (m, ld) = (model.n_joints(), padded_width(model.ndof()));
            for step in model.rope.steps.iter().chain(&model.rope.output_steps) {
                for (g, spread) in model.rope.basis.groups.iter().zip(&step.spread) {
                    assert!(spread.chunks.end * CHUNK <= ld);
                    let first = spread.chunks.start * CHUNK;
                    for (k, (&f1, &f2)) in spread.phi1.iter().zip(&spread.phi2).enumerate() {
                        let col = first + k;
                        let in_group = col >= m && g.cols.contains(&(col - m));
                        assert_eq!(f1, if in_group { step.phi1[col - m] } else { 0.0 });
                        assert_eq!(f2, if in_group { step.phi2[col - m] } else { 0.0 });
                    }
                    // Every column of the group lies in the covered chunks.
                    assert!(first <= m + g.cols.start && m + g.cols.end <= spread.chunks.end * CHUNK);
                }
            }
        }
    }

    #[test]
    fn json_round_trip_and_partial_and_unknown_keys() {
        let d = ModelDescription::default();
        assert_eq!(ModelDescription::from_json(&d.to_json()).unwrap(), d);
        let p = ModelDescription::from_json(r#"{"rope": {"points": 8, "strains": ["torsion", "bend_y", "bend_z"], "order": 5}}"#).unwrap();
        assert_eq!(p.rope.points, 8);
        assert_eq!(p.rope.length, 1.0);
        assert_eq!(WhipModel::new(p).unwrap().n_rope(), 18);
        let err = ModelDescription::from_json(r#"{"rope": {"lenght": 2.0}}"#).unwrap_err();
        assert!(err.to_string().contains("lenght"), "{err}");
        let err = WhipModel::from_json(r#"{"rope": {"strains": ["twist"]}}"#).unwrap_err();
        assert!(err.to_string().contains("twist"), "{err}");
    }

    #[test]
    fn stiffness_is_block_diagonal_with_euler_bernoulli_scaling() {
        let m = WhipModel::whip20();
        let n = m.n_rope();
        let k = &m.rope.stiffness;
        // Constant bending mode q: curvature q/L, energy ½ EI L (q/L)² → K_00 = EI / L.
        let r = m.description.rope.radius;
        let ei = 1e6 * std::f64::consts::PI * r.powi(4) / 4.0;
        assert!((k[0] - ei / 1.0).abs() < 1e-12 * ei);
        for a in 0..9 {
            for b in 9..18 {
                assert_eq!(k[a * n + b], 0.0);
            }
        }
    }
}
