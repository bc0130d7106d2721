//! Property tests: the association searches against brute force, and the EKF against a
//! naive dense implementation written here from the textbook equations.

#![allow(non_snake_case)]

use approx::relative_eq;
use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, Vector2, Vector3};
use proptest::prelude::*;
use vpslam::assoc::gating::{self, Chi2Table, Compat};
use vpslam::assoc::jcbb::{self, Hypothesis};
use vpslam::assoc::linear::{joint_nis_direct, EkfModel, JointNis};
use vpslam::assoc::problem::StateProblem;
use vpslam::assoc::{icnn, scnn, AssocConfig, JointModel};
use vpslam::ekf::Ekf;
use vpslam::geometry::wrap_angle;
use vpslam::model::{BearingConvention, MotionModel, RangeBearing, VictoriaPark};

// ---------------------------------------------------------------------------------------
// Association.

/// A small random problem: up to 5 landmarks clustered 8–14 m ahead of a sensor at the
/// origin heading +y, a random SPD covariance with correlations (P = L Lᵀ), and up to 4
/// measurements, each a noisy observation of a random landmark from a perturbed pose or
/// a clutter point in the same area.
#[derive(Clone, Debug)]
struct Case {
    lms: Vec<(f64, f64)>,
    L: Vec<f64>,
    meas: Vec<(Option<usize>, f64, f64)>,
    pose_err: (f64, f64, f64),
}

fn case() -> impl Strategy<Value = Case> {
    (1usize..=5, 0usize..=4).prop_flat_map(|(n, m)| {
        let d = 3 + 2 * n;
        (
            prop::collection::vec((-4.0..4.0f64, 8.0..14.0f64), n),
            prop::collection::vec(-0.3..0.3f64, d * d),
            prop::collection::vec((prop::option::weighted(0.8, 0..n), -4.0..4.0f64, 8.0..14.0f64), m),
            (-1.0..1.0f64, -1.0..1.0f64, -0.03..0.03f64),
        )
            .prop_map(|(lms, L, meas, pose_err)| Case {
                lms,
                L,
                meas,
                pose_err,
            })
    })
}

fn problem(c: &Case) -> StateProblem {
    let n = c.lms.len();
    let d = 3 + 2 * n;
    let mut L = DMatrix::from_row_slice(d, d, &c.L).lower_triangle();
    for i in 0..d {
        L[(i, i)] = L[(i, i)].abs()
            + if i < 2 {
                0.5
            } else if i == 2 {
                0.02
            } else {
                0.15
            };
    }
    let P = &L * L.transpose();
    let mut x = DVector::zeros(d);
    x[2] = std::f64::consts::FRAC_PI_2;
    for (j, (a, b)) in c.lms.iter().enumerate() {
        x[3 + 2 * j] = *a;
        x[4 + 2 * j] = *b;
    }
    let sensor = RangeBearing::new(BearingConvention::Laser, 0.1, 0.01, 40.0);
    let truth = Vector3::new(c.pose_err.0, c.pose_err.1, x[2] + c.pose_err.2);
    let z = c
        .meas
        .iter()
        .map(|(j, a, b)| {
            let p = match j {
                Some(j) => Vector2::new(x[3 + 2 * j] + 0.1 * a, x[4 + 2 * j] + 0.1 * (b - 11.0)),
                None => Vector2::new(*a, *b),
            };
            sensor.predict(&truth, &p)
        })
        .collect();
    StateProblem {
        x,
        P,
        z,
        sensor,
        cfg: AssocConfig::default(),
    }
}

/// Every injective assignment of measurements to individually compatible candidates.
fn enumerate(
    compat: &Compat,
    i: usize,
    used: &mut Vec<bool>,
    cur: &mut Vec<Option<usize>>,
    out: &mut Vec<Vec<Option<usize>>>,
) {
    if i == cur.len() {
        out.push(cur.clone());
        return;
    }
    cur[i] = None;
    enumerate(compat, i + 1, used, cur, out);
    for c in &compat.candidates[i] {
        if !used[c.j] {
            used[c.j] = true;
            cur[i] = Some(c.j);
            enumerate(compat, i + 1, used, cur, out);
            used[c.j] = false;
            cur[i] = None;
        }
    }
}

fn pairings(h: &[Option<usize>]) -> usize {
    h.iter().flatten().count()
}

fn no_feature_twice(h: &[Option<usize>]) -> bool {
    let mut js: Vec<usize> = h.iter().flatten().copied().collect();
    let k = js.len();
    js.sort_unstable();
    js.dedup();
    js.len() == k
}

/// Joint NIS of every prefix (in measurement order) of `h`, the last being `h`'s own.
fn prefix_nis(model: &dyn JointModel, z: &[Vector2<f64>], h: &[Option<usize>]) -> Vec<(usize, f64)> {
    let mut partial = vec![None; h.len()];
    let mut out = Vec::new();
    for (i, p) in h.iter().enumerate() {
        if p.is_some() {
            partial[i] = *p;
            out.push((
                pairings(&partial),
                joint_nis_direct(model, z, &partial).expect("PD"),
            ));
        }
    }
    out
}

fn near(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
}

struct Solved {
    compat: Compat,
    chi2: Chi2Table,
    jcbb: Hypothesis,
    scnn: Hypothesis,
    icnn: Hypothesis,
}

fn solve_all(p: &StateProblem) -> Solved {
    let frame = p.frame();
    let model = EkfModel::all(&frame).expect("valid");
    let compat = gating::individual(&model, &p.z, gating::chi2_quantile(0.99, 2)).expect("PD");
    let chi2 = Chi2Table::new(0.99, 2 * p.z.len());
    let order: Vec<usize> = (0..p.z.len()).collect();
    Solved {
        jcbb: jcbb::search(&model, &p.z, &compat, &chi2, None, jcbb::Bound::default()).expect("PD"),
        scnn: scnn::solve(&model, &p.z, &compat, &chi2, &order).expect("PD"),
        icnn: icnn::solve(&model, &p.z, &compat).expect("PD"),
        compat,
        chi2,
    }
}

proptest! {
    #[test]
    fn jcbb_is_optimal_among_interpretation_tree_hypotheses(c in case()) {
        let p = problem(&c);
        let frame = p.frame();
        let model = EkfModel::all(&frame).expect("valid");
        let s = solve_all(&p);
        let m = p.z.len();
        let mut all = Vec::new();
        enumerate(&s.compat, 0, &mut vec![false; model.len()], &mut vec![None; m], &mut all);
        // Hypotheses JCBB may return: every prefix jointly compatible. Skip cases where a
        // joint NIS sits within rounding of its threshold.
        let mut best: Option<(usize, f64)> = None;
        for h in &all {
            let pre = prefix_nis(&model, &p.z, h);
            prop_assume!(pre.iter().all(|(k, d)| !near(*d, s.chi2.get(2 * k))));
            if pre.iter().all(|(k, d)| *d <= s.chi2.get(2 * k)) {
                let (k, d) = (pairings(h), pre.last().map_or(0.0, |x| x.1));
                best = match best {
                    Some((bk, bd)) if bk > k || (bk == k && bd <= d) => Some((bk, bd)),
                    _ => Some((k, d)),
                };
            }
        }
        let (bk, bd) = best.expect("the empty hypothesis always qualifies");
        let h = &s.jcbb;
        prop_assert!(no_feature_twice(&h.pairs));
        prop_assert_eq!(h.pairings(), bk);
        prop_assert!(near(h.joint_nis, bd), "JCBB D {} vs brute force {}", h.joint_nis, bd);
        let direct = joint_nis_direct(&model, &p.z, &h.pairs).expect("PD");
        prop_assert!(near(h.joint_nis, direct));
        prop_assert!(direct <= s.chi2.get(2 * h.pairings()));
    }

    #[test]
    fn jcbb_pairs_at_least_as_many_as_scnn_and_no_method_reuses_a_feature(c in case()) {
        let p = problem(&c);
        let frame = p.frame();
        let model = EkfModel::all(&frame).expect("valid");
        let s = solve_all(&p);
        prop_assert!(s.jcbb.pairings() >= s.scnn.pairings());
        for h in [&s.jcbb, &s.scnn, &s.icnn] {
            prop_assert!(no_feature_twice(&h.pairs));
            prop_assert_eq!(h.pairs.len(), p.z.len());
            for (i, pj) in h.pairs.iter().enumerate() {
                if let Some(j) = pj {
                    prop_assert!(s.compat.candidates[i].iter().any(|c| c.j == *j));
                }
            }
            prop_assert!(near(h.joint_nis, joint_nis_direct(&model, &p.z, &h.pairs).expect("PD")));
        }
        prop_assert!(s.scnn.joint_nis <= s.chi2.get(2 * s.scnn.pairings()) * (1.0 + 1e-12));
    }

    #[test]
    fn incremental_joint_nis_equals_direct(c in case(), picks in prop::collection::vec(0usize..5, 4)) {
        let p = problem(&c);
        let frame = p.frame();
        let model = EkfModel::all(&frame).expect("valid");
        let n = model.len();
        let mut jn = JointNis::new(p.z.len());
        let mut used = vec![false; n];
        let mut partial = vec![None; p.z.len()];
        for (i, z) in p.z.iter().enumerate() {
            let j = picks[i] % n;
            if used[j] {
                continue;
            }
            used[j] = true;
            partial[i] = Some(j);
            let d = jn.push(&model, &model.innovation(z, j), j).expect("PD");
            let direct = joint_nis_direct(&model, &p.z, &partial).expect("PD");
            prop_assert!(near(d, direct), "incremental {} direct {}", d, direct);
        }
    }
}

// ---------------------------------------------------------------------------------------
// EKF.

/// The textbook dense EKF-SLAM: full `F P Fᵀ`, dense `H`, `K = P Hᵀ S⁻¹`, `(I − K H) P`, and
/// augmentation `J [P 0; 0 R] Jᵀ`.
#[derive(Clone, Debug)]
struct Naive {
    x: DVector<f64>,
    P: DMatrix<f64>,
}

impl Naive {
    fn pose(&self) -> Vector3<f64> {
        Vector3::new(self.x[0], self.x[1], self.x[2])
    }

    fn predict(&mut self, m: &dyn MotionModel, u: &Vector2<f64>, Q: &Matrix2<f64>, dt: f64) {
        let d = self.x.len();
        let (Fx, Fu) = m.jacobians(&self.pose(), u, dt);
        let mut F = DMatrix::identity(d, d);
        F.view_mut((0, 0), (3, 3)).copy_from(&Fx);
        let mut G = DMatrix::zeros(d, 2);
        G.view_mut((0, 0), (3, 2)).copy_from(&Fu);
        let np = m.predict(&self.pose(), u, dt);
        self.x.rows_mut(0, 3).copy_from(&np);
        self.P = &F * &self.P * F.transpose() + &G * Q * G.transpose();
    }

    fn update(&mut self, s: &RangeBearing, pairs: &[(usize, Vector2<f64>)]) {
        let d = self.x.len();
        let k = pairs.len();
        let pose = self.pose();
        let mut H = DMatrix::zeros(2 * k, d);
        let mut nu = DVector::zeros(2 * k);
        let mut R = DMatrix::zeros(2 * k, 2 * k);
        for (t, (j, z)) in pairs.iter().enumerate() {
            let lm = Vector2::new(self.x[3 + 2 * j], self.x[4 + 2 * j]);
            let (Hx, Hl) = s.jacobians(&pose, &lm);
            H.view_mut((2 * t, 0), (2, 3)).copy_from(&Hx);
            H.view_mut((2 * t, 3 + 2 * j), (2, 2)).copy_from(&Hl);
            let v = RangeBearing::innovation(z, &s.predict(&pose, &lm));
            nu.rows_mut(2 * t, 2).copy_from(&v);
            R.view_mut((2 * t, 2 * t), (2, 2)).copy_from(&s.R);
        }
        let S = &H * &self.P * H.transpose() + R;
        let K = &self.P * H.transpose() * S.try_inverse().expect("invertible");
        self.x += &K * nu;
        self.x[2] = wrap_angle(self.x[2]);
        self.P = (DMatrix::identity(d, d) - &K * &H) * &self.P;
    }

    fn augment(&mut self, s: &RangeBearing, z: &Vector2<f64>) {
        let d = self.x.len();
        let pose = self.pose();
        let (Gx, Gz) = s.inverse_jacobians(&pose, z);
        let mut J = DMatrix::zeros(d + 2, d + 2);
        J.view_mut((0, 0), (d, d)).fill_with_identity();
        J.view_mut((d, 0), (2, 3)).copy_from(&Gx);
        J.view_mut((d, d), (2, 2)).copy_from(&Gz);
        let mut Pa = DMatrix::zeros(d + 2, d + 2);
        Pa.view_mut((0, 0), (d, d)).copy_from(&self.P);
        Pa.view_mut((d, d), (2, 2)).copy_from(&s.R);
        self.P = &J * Pa * J.transpose();
        let lm = s.inverse(&pose, z);
        self.x = self.x.clone().insert_rows(d, 2, 0.0);
        self.x[d] = lm.x;
        self.x[d + 1] = lm.y;
    }
}

#[derive(Clone, Debug)]
enum Op {
    Predict {
        v: f64,
        steer: f64,
        dt: f64,
    },
    Augment {
        range: f64,
        bearing: f64,
    },
    /// Observe landmarks `picks[t] % n` with noise `(dr, db)`.
    Update {
        picks: Vec<(usize, f64, f64)>,
    },
    Remove {
        pick: usize,
    },
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        3 => (0.0..4.0f64, -0.4..0.4f64, 0.01..0.3f64).prop_map(|(v, steer, dt)| Op::Predict { v, steer, dt }),
        3 => (5.0..30.0f64, 0.2..2.9f64).prop_map(|(range, bearing)| Op::Augment { range, bearing }),
        3 => prop::collection::vec((0usize..64, -0.3..0.3f64, -0.02..0.02f64), 1..4)
            .prop_map(|picks| Op::Update { picks }),
        1 => (0usize..64).prop_map(|pick| Op::Remove { pick }),
    ]
}

fn sensor() -> RangeBearing {
    RangeBearing::new(BearingConvention::Laser, 0.3, 1.0f64.to_radians(), 40.0)
}

fn q() -> Matrix2<f64> {
    Matrix2::from_diagonal(&Vector2::new(0.8 * 0.8, 1.8f64.to_radians().powi(2)))
}

fn close(a: &DMatrix<f64>, b: &DMatrix<f64>) -> bool {
    a.shape() == b.shape()
        && a.iter()
            .zip(b.iter())
            .all(|(x, y)| relative_eq!(*x, *y, epsilon = 1e-9, max_relative = 1e-9))
}

proptest! {
    #[test]
    fn ekf_matches_naive_dense_ekf_and_stays_healthy(
        p0 in (0.001..0.5f64, 0.001..0.5f64, 1e-5..0.01f64),
        ops in prop::collection::vec(op(), 1..14),
    ) {
        let s = sensor();
        let vp = VictoriaPark::default();
        let P0 = Matrix3::from_diagonal(&Vector3::new(p0.0, p0.1, p0.2));
        let pose = Vector3::new(2.0, -1.0, 0.7);
        let mut e = Ekf::new(pose, P0);
        let mut nv = Naive { x: DVector::from_column_slice(pose.as_slice()), P: DMatrix::from_column_slice(3, 3, P0.as_slice()) };
        for op in &ops {
            match op {
                Op::Predict { v, steer, dt } => {
                    let before = e.P().into_owned();
                    let u = Vector2::new(*v, *steer);
                    e.predict(&vp, &u, &q(), *dt);
                    nv.predict(&vp, &u, &q(), *dt);
                    let d = e.dim();
                    // Only the vehicle rows and columns move; the landmark block is untouched.
                    let after = e.P().view((3, 3), (d - 3, d - 3)).into_owned();
                    prop_assert_eq!(after, before.view((3, 3), (d - 3, d - 3)).into_owned());
                }
                Op::Augment { range, bearing } => {
                    let z = Vector2::new(*range, *bearing);
                    let j = e.augment(&s, &z);
                    prop_assert_eq!(j, e.n_landmarks() - 1);
                    nv.augment(&s, &z);
                }
                Op::Update { picks } => {
                    let n = e.n_landmarks();
                    if n == 0 {
                        continue;
                    }
                    let pairs: Vec<(usize, Vector2<f64>)> = picks
                        .iter()
                        .map(|(k, dr, db)| {
                            let j = k % n;
                            let zhat = s.predict(&e.pose(), &e.landmark(j));
                            (j, Vector2::new(zhat.x + dr, wrap_angle(zhat.y + db)))
                        })
                        .collect();
                    e.update(&s, &pairs).expect("PD");
                    nv.update(&s, &pairs);
                }
                Op::Remove { pick } => {
                    let n = e.n_landmarks();
                    if n == 0 {
                        continue;
                    }
                    let j = pick % n;
                    e.remove_landmark(j);
                    let c = 3 + 2 * j;
                    nv.x = nv.x.clone().remove_rows(c, 2);
                    nv.P = nv.P.clone().remove_rows(c, 2).remove_columns(c, 2);
                }
            }
            e.check_health(1e-9).map_err(|err| TestCaseError::fail(format!("{err} after {op:?}")))?;
            let nx = DMatrix::from_column_slice(nv.x.len(), 1, nv.x.as_slice());
            let ex = DMatrix::from_column_slice(e.dim(), 1, e.x().into_owned().as_slice());
            prop_assert!(close(&ex, &nx), "state differs after {:?}", op);
            let sym = (&nv.P + nv.P.transpose()) * 0.5;
            prop_assert!(close(&e.P().into_owned(), &sym), "covariance differs after {:?}", op);
        }
    }
}
