//! The bundle-adjustment problem's layout, its linearisation, and the damped Gauss–Newton step through the
//! Schur complement on the points.

use heapscan_pointcloud::parallel::tree_fold;
use nalgebra::{Isometry3, Matrix3, Point3, SMatrix, SVector, UnitQuaternion, Vector2, Vector3};
use rayon::prelude::*;

use super::Loss;
use crate::camera::{Camera, INTRINSIC_PARAMS};
use crate::error::{Error, Result};
use crate::reconstruction::{Observation, Reconstruction};

/// Points folded sequentially per leaf of the reductions: at least 64, and at most 64 leaves (each leaf of the
/// normal equations holds an n × n matrix). Fixed by the count alone, so the sums come out the same on every run.
fn leaf_of(points: usize) -> usize {
    points.div_ceil(64).max(64)
}

/// Camera-side parameters touched by one observation: 6 of the pose, then the intrinsics.
const LOCAL: usize = 6 + INTRINSIC_PARAMS;
type Slots = [Option<usize>; LOCAL];
type LocalJacobian = SMatrix<f64, 2, LOCAL>;

/// Which parameters move and where they sit in the camera-side vector.
pub(super) struct Problem {
    /// Per image: pose slots (δω, δt), `None` when held or not in the problem.
    pose_slots: Vec<[Option<usize>; 6]>,
    /// Per camera: intrinsic slots.
    intrinsic_slots: Vec<[Option<usize>; INTRINSIC_PARAMS]>,
    /// Points in the problem with their observations by registered images.
    points: Vec<(u64, Vec<Observation>)>,
    /// Whether points move.
    points_vary: bool,
    /// Number of camera-side parameters.
    n: usize,
}

/// A step of all parameters.
pub(super) struct Step {
    camera: Vec<f64>,
    points: Vec<Vector3<f64>>,
    /// Predicted cost reduction of the linear model.
    pub predicted_reduction: f64,
    /// Euclidean norm of the whole step.
    pub norm: f64,
}

/// Saved values to undo a rejected step.
pub(super) struct Saved {
    poses: Vec<(usize, Isometry3<f64>)>,
    cameras: Vec<Camera>,
    points: Vec<Point3<f64>>,
}

/// One observation linearised: weighted residual and Jacobians.
struct Linearised {
    slots: Slots,
    residual: Vector2<f64>,
    jc: LocalJacobian,
    jp: SMatrix<f64, 2, 3>,
}

/// One point's share of the normal equations.
struct PointBlock {
    /// (V + λD)⁻¹.
    v_inv: Matrix3<f64>,
    /// Point gradient.
    gp: Vector3<f64>,
    /// Damping diagonal of the point.
    dp: Vector3<f64>,
    /// Per observation: slots and W = Jcᵀ Jp.
    w: Vec<(Slots, SMatrix<f64, LOCAL, 3>)>,
}

/// Dense accumulators of the reduced system.
struct Reduced {
    s: Vec<f64>,
    rhs: Vec<f64>,
    gc: Vec<f64>,
    diag: Vec<f64>,
}

impl Reduced {
    fn zeros(n: usize) -> Self {
        Self { s: vec![0.0; n * n], rhs: vec![0.0; n], gc: vec![0.0; n], diag: vec![0.0; n] }
    }

    fn add(mut self, other: Self) -> Self {
        for (a, b) in self.s.iter_mut().zip(&other.s) {
            *a += b;
        }
        for (a, b) in self.rhs.iter_mut().zip(&other.rhs) {
            *a += b;
        }
        for (a, b) in self.gc.iter_mut().zip(&other.gc) {
            *a += b;
        }
        for (a, b) in self.diag.iter_mut().zip(&other.diag) {
            *a += b;
        }
        self
    }
}

/// A moving parameter of one observation: its global index, its row of W and of W V⁻¹.
type CompactRow = (usize, Vector3<f64>, Vector3<f64>);

/// The `(local, global)` indices of the parameters that move.
fn compact(slots: &Slots) -> Vec<(usize, usize)> {
    slots.iter().enumerate().filter_map(|(k, s)| s.map(|g| (k, g))).collect()
}

/// Marquardt's scaling of the damping, clamped as Ceres does.
fn damping(d: f64) -> f64 {
    d.clamp(1e-6, 1e32)
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

impl Problem {
    pub(super) fn new(rec: &Reconstruction, config: &super::BundleConfig) -> Result<Self> {
        let mut n = 0usize;
        let mut pose_slots = vec![[None; 6]; rec.images.len()];
        let mut in_problem = vec![false; rec.images.len()];
        let mut cameras_used = vec![false; rec.cameras.len()];
        for &i in &config.images {
            let image = rec.images.get(i).ok_or_else(|| Error::option("images", format!("no image {i}")))?;
            if !image.is_registered() {
                return Err(Error::option("images", format!("image {} is not registered", image.name)));
            }
            if in_problem[i] {
                continue;
            }
            in_problem[i] = true;
            cameras_used[image.camera] = true;
            if config.constant_poses.contains(&i) {
                continue;
            }
            for (k, slot) in pose_slots[i].iter_mut().enumerate() {
                if k >= 3 && config.constant_translation.contains(&(i, k - 3)) {
                    continue;
                }
                *slot = Some(n);
                n += 1;
            }
        }
        let refine = [
            config.refine_focal,
            config.refine_principal_point,
            config.refine_principal_point,
            config.refine_distortion,
            config.refine_distortion,
        ];
        let mut intrinsic_slots = vec![[None; INTRINSIC_PARAMS]; rec.cameras.len()];
        for (c, slots) in intrinsic_slots.iter_mut().enumerate() {
            if !cameras_used[c] {
                continue;
            }
            for (k, slot) in slots.iter_mut().enumerate() {
                if refine[k] {
                    *slot = Some(n);
                    n += 1;
                }
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        for &i in &config.images {
            for id in rec.images[i].point_of.iter().flatten() {
                seen.insert(*id);
            }
        }
        let points = seen
            .into_iter()
            .filter_map(|id| {
                let p = rec.points.get(&id)?;
                let obs: Vec<Observation> =
                    p.track.iter().copied().filter(|o| rec.images[o.image].is_registered()).collect();
                (obs.len() >= 2 || config.constant_points).then_some((id, obs))
            })
            .collect();
        Ok(Self { pose_slots, intrinsic_slots, points, points_vary: !config.constant_points, n })
    }

    pub(super) fn observation_count(&self) -> usize {
        self.points.iter().map(|(_, o)| o.len()).sum()
    }

    pub(super) fn camera_parameters(&self) -> usize {
        self.n
    }

    pub(super) fn variable_points(&self) -> usize {
        if self.points_vary { self.points.len() } else { 0 }
    }

    fn slots(&self, rec: &Reconstruction, o: Observation) -> Slots {
        let mut s = [None; LOCAL];
        s[..6].copy_from_slice(&self.pose_slots[o.image]);
        s[6..].copy_from_slice(&self.intrinsic_slots[rec.images[o.image].camera]);
        s
    }

    /// ½ Σ ρ(|r|²) and Σ |r|²; a point behind a camera costs as an error of 10⁴ px.
    pub(super) fn cost(&self, rec: &Reconstruction, loss: &Loss) -> (f64, f64) {
        tree_fold(
            &self.points,
            leaf_of(self.points.len()),
            || (0.0, 0.0),
            |mut acc, (id, obs)| {
                let x = rec.points[id].point_in_world;
                for &o in obs {
                    let s = residual(rec, o, &x).map_or(1e8, |r| r.norm_squared());
                    acc.0 += 0.5 * loss.rho(s);
                    acc.1 += s;
                }
                acc
            },
            |a, b| (a.0 + b.0, a.1 + b.1),
        )
    }

    fn linearise(
        &self,
        rec: &Reconstruction,
        o: Observation,
        x: &Point3<f64>,
        loss: &Loss,
    ) -> Option<Linearised> {
        let image = &rec.images[o.image];
        let pose = image.cam_from_world?;
        let camera = &rec.cameras[image.camera];
        let rx = pose.rotation * x.coords;
        let p_cam = Point3::from(rx + pose.translation.vector);
        let proj = camera.project_with_jacobians(&p_cam)?;
        let r = proj.pixel - image.keypoints[o.keypoint].coords;
        let w = loss.weight(r.norm_squared()).sqrt();
        let mut jc = LocalJacobian::zeros();
        jc.fixed_view_mut::<2, 3>(0, 0).copy_from(&(proj.d_point * -skew(&rx)));
        jc.fixed_view_mut::<2, 3>(0, 3).copy_from(&proj.d_point);
        jc.fixed_view_mut::<2, INTRINSIC_PARAMS>(0, 6).copy_from(&proj.d_intrinsics);
        let jp = proj.d_point * pose.rotation.to_rotation_matrix().matrix();
        Some(Linearised { slots: self.slots(rec, o), residual: r * w, jc: jc * w, jp: jp * w })
    }

    /// The damped Gauss–Newton step, `None` when the reduced system is not positive definite.
    pub(super) fn step(
        &self,
        rec: &Reconstruction,
        loss: &Loss,
        lambda: f64,
        dense_max: usize,
    ) -> Option<Step> {
        let n = self.n;
        let blocks: Vec<(PointBlock, Vec<Linearised>)> = self
            .points
            .par_iter()
            .map(|(id, obs)| {
                let x = rec.points[id].point_in_world;
                let lin: Vec<Linearised> =
                    obs.iter().filter_map(|&o| self.linearise(rec, o, &x, loss)).collect();
                let mut v = Matrix3::zeros();
                let mut gp = Vector3::zeros();
                let mut w = Vec::with_capacity(lin.len());
                for l in &lin {
                    v += l.jp.transpose() * l.jp;
                    gp += l.jp.transpose() * l.residual;
                    w.push((l.slots, l.jc.transpose() * l.jp));
                }
                let dp = Vector3::new(damping(v[(0, 0)]), damping(v[(1, 1)]), damping(v[(2, 2)])) * lambda;
                let v_inv = if self.points_vary {
                    (v + Matrix3::from_diagonal(&dp)).try_inverse().unwrap_or_else(Matrix3::zeros)
                } else {
                    Matrix3::zeros()
                };
                (PointBlock { v_inv, gp, dp, w }, lin)
            })
            .collect();
        let reduced = tree_fold(
            &blocks,
            leaf_of(blocks.len()),
            || Reduced::zeros(n),
            |mut acc, (block, lin)| {
                for l in lin {
                    let present = compact(&l.slots);
                    let jtj = l.jc.transpose() * l.jc;
                    let jtr = l.jc.transpose() * l.residual;
                    for &(a, ia) in &present {
                        acc.gc[ia] += jtr[a];
                        acc.rhs[ia] -= jtr[a];
                        acc.diag[ia] += jtj[(a, a)];
                        let row = &mut acc.s[ia * n..(ia + 1) * n];
                        for &(b, ib) in &present {
                            row[ib] += jtj[(a, b)];
                        }
                    }
                }
                if self.points_vary {
                    // Compact rows of W and of W V⁻¹ over the moving parameters of each observation.
                    let rows: Vec<Vec<CompactRow>> = block
                        .w
                        .iter()
                        .map(|(sl, w)| {
                            let wv = w * block.v_inv;
                            compact(sl)
                                .into_iter()
                                .map(|(a, ia)| (ia, w.row(a).transpose(), wv.row(a).transpose()))
                                .collect()
                        })
                        .collect();
                    for (ka, ra) in rows.iter().enumerate() {
                        for (ia, _, wva) in ra {
                            acc.rhs[*ia] += wva.dot(&block.gp);
                        }
                        // Each unordered pair once: the block and its transpose.
                        for (kb, rb) in rows.iter().enumerate().skip(ka) {
                            for (ia, _, wva) in ra {
                                for (ib, wb, _) in rb {
                                    let v = wva.dot(wb);
                                    acc.s[ia * n + ib] -= v;
                                    if kb != ka {
                                        acc.s[ib * n + ia] -= v;
                                    }
                                }
                            }
                        }
                    }
                }
                acc
            },
            Reduced::add,
        );
        let mut s = reduced.s;
        let dc: Vec<f64> = reduced.diag.iter().map(|&d| lambda * damping(d)).collect();
        for i in 0..n {
            s[i * n + i] += dc[i];
        }
        let camera = if n == 0 {
            Vec::new()
        } else if n <= dense_max {
            solve_dense(&s, &reduced.rhs, n)?
        } else {
            solve_pcg(&s, &reduced.rhs, n)
        };
        let points: Vec<Vector3<f64>> = blocks
            .par_iter()
            .map(|(block, _)| {
                if !self.points_vary {
                    return Vector3::zeros();
                }
                let mut b = -block.gp;
                for (sa, wa) in &block.w {
                    let mut dc_local = SVector::<f64, LOCAL>::zeros();
                    for (a, slot) in sa.iter().enumerate() {
                        if let Some(i) = *slot {
                            dc_local[a] = camera[i];
                        }
                    }
                    b -= wa.transpose() * dc_local;
                }
                block.v_inv * b
            })
            .collect();
        // Predicted reduction ½ δᵀ (λ D δ − g).
        let mut predicted = 0.0;
        for i in 0..n {
            predicted += 0.5 * camera[i] * (dc[i] * camera[i] - reduced.gc[i]);
        }
        for ((block, _), dp) in blocks.iter().zip(&points) {
            predicted += 0.5 * dp.dot(&(block.dp.component_mul(dp) - block.gp));
        }
        let norm = (camera.iter().map(|x| x * x).sum::<f64>()
            + points.iter().map(|p| p.norm_squared()).sum::<f64>())
        .sqrt();
        if !norm.is_finite() {
            return None;
        }
        Some(Step { camera, points, predicted_reduction: predicted, norm })
    }

    pub(super) fn save(&self, rec: &Reconstruction) -> Saved {
        Saved {
            poses: (0..rec.images.len())
                .filter(|&i| self.pose_slots[i].iter().any(Option::is_some))
                .filter_map(|i| rec.images[i].cam_from_world.map(|p| (i, p)))
                .collect(),
            cameras: rec.cameras.clone(),
            points: self.points.iter().map(|(id, _)| rec.points[id].point_in_world).collect(),
        }
    }

    pub(super) fn restore(&self, rec: &mut Reconstruction, saved: Saved) {
        for (i, p) in saved.poses {
            rec.images[i].cam_from_world = Some(p);
        }
        rec.cameras = saved.cameras;
        for ((id, _), p) in self.points.iter().zip(saved.points) {
            if let Some(point) = rec.points.get_mut(id) {
                point.point_in_world = p;
            }
        }
    }

    pub(super) fn apply(&self, rec: &mut Reconstruction, step: &Step) {
        let get = |slot: Option<usize>| slot.map_or(0.0, |i| step.camera[i]);
        for (i, slots) in self.pose_slots.iter().enumerate() {
            if slots.iter().all(Option::is_none) {
                continue;
            }
            let Some(pose) = rec.images[i].cam_from_world.as_mut() else { continue };
            let dw = Vector3::new(get(slots[0]), get(slots[1]), get(slots[2]));
            let dt = Vector3::new(get(slots[3]), get(slots[4]), get(slots[5]));
            pose.rotation = UnitQuaternion::from_scaled_axis(dw) * pose.rotation;
            pose.translation.vector += dt;
        }
        for (c, slots) in self.intrinsic_slots.iter().enumerate() {
            let mut p = rec.cameras[c].params();
            for (k, slot) in slots.iter().enumerate() {
                p[k] += get(*slot);
            }
            rec.cameras[c].set_params(&p);
        }
        if self.points_vary {
            for ((id, _), d) in self.points.iter().zip(&step.points) {
                if let Some(point) = rec.points.get_mut(id) {
                    point.point_in_world += d;
                }
            }
        }
    }

    /// Norm of the moving parameters, for the relative step test.
    pub(super) fn parameter_norm(&self, rec: &Reconstruction) -> f64 {
        let mut sq = 0.0;
        for (i, slots) in self.pose_slots.iter().enumerate() {
            if let (true, Some(p)) = (slots.iter().any(Option::is_some), rec.images[i].cam_from_world) {
                sq += p.translation.vector.norm_squared() + p.rotation.scaled_axis().norm_squared();
            }
        }
        if self.points_vary {
            sq += self
                .points
                .iter()
                .map(|(id, _)| rec.points[id].point_in_world.coords.norm_squared())
                .sum::<f64>();
        }
        sq.sqrt()
    }
}

/// Weighted residual-free reprojection residual (px) of one observation.
fn residual(rec: &Reconstruction, o: Observation, x: &Point3<f64>) -> Option<Vector2<f64>> {
    let image = &rec.images[o.image];
    let pose = image.cam_from_world?;
    let px = rec.cameras[image.camera].project(&(pose * x))?;
    Some(px.coords - image.keypoints[o.keypoint].coords)
}

fn solve_dense(s: &[f64], rhs: &[f64], n: usize) -> Option<Vec<f64>> {
    use faer::linalg::solvers::SolveCore;
    let m = faer::Mat::<f64>::from_fn(n, n, |i, j| s[i * n + j]);
    let llt = m.llt(faer::Side::Lower).ok()?;
    let mut x = faer::Mat::<f64>::from_fn(n, 1, |i, _| rhs[i]);
    llt.solve_in_place_with_conj(faer::Conj::No, x.as_mut());
    let out: Vec<f64> = (0..n).map(|i| x[(i, 0)]).collect();
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// Jacobi-preconditioned conjugate gradients on the reduced system.
fn solve_pcg(s: &[f64], rhs: &[f64], n: usize) -> Vec<f64> {
    let mul = |x: &[f64]| -> Vec<f64> {
        s.par_chunks(n).map(|row| row.iter().zip(x).map(|(a, b)| a * b).sum()).collect()
    };
    let inv_diag: Vec<f64> = (0..n).map(|i| 1.0 / s[i * n + i].max(1e-12)).collect();
    let mut x = vec![0.0; n];
    let mut r = rhs.to_vec();
    let mut z: Vec<f64> = r.iter().zip(&inv_diag).map(|(a, b)| a * b).collect();
    let mut p = z.clone();
    let mut rz: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
    let b_norm = rhs.iter().map(|v| v * v).sum::<f64>().sqrt().max(f64::MIN_POSITIVE);
    for _ in 0..n.min(500) {
        let ap = mul(&p);
        let pap: f64 = p.iter().zip(&ap).map(|(a, b)| a * b).sum();
        if pap <= 0.0 {
            break;
        }
        let alpha = rz / pap;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * ap[i];
        }
        if r.iter().map(|v| v * v).sum::<f64>().sqrt() < 1e-10 * b_norm {
            break;
        }
        z = r.iter().zip(&inv_diag).map(|(a, b)| a * b).collect();
        let rz_new: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bundle_adjustment::BundleConfig;
    use crate::synthetic::{SyntheticOptions, synthetic_problem};

    #[test]
    fn pose_jacobian_matches_finite_differences_of_the_update() {
        let (rec, _) = synthetic_problem(&SyntheticOptions { cameras: 4, points: 50, ..Default::default() });
        let mut config = BundleConfig::global(&rec);
        config.constant_poses.clear();
        config.constant_translation.clear();
        config.refine_focal = true;
        config.refine_distortion = true;
        let problem = Problem::new(&rec, &config).unwrap();
        let (id, obs) = &problem.points[7];
        let x = rec.points[id].point_in_world;
        let o = obs[1];
        let lin = problem.linearise(&rec, o, &x, &Loss::Trivial).unwrap();
        let h = 1e-7;
        for k in 0..6 {
            let mut moved = [rec.clone(), rec.clone()];
            for (m, sign) in moved.iter_mut().zip([1.0, -1.0]) {
                let pose = m.images[o.image].cam_from_world.as_mut().unwrap();
                let mut d = Vector3::zeros();
                d[k % 3] = sign * h;
                if k < 3 {
                    pose.rotation = UnitQuaternion::from_scaled_axis(d) * pose.rotation;
                } else {
                    pose.translation.vector += d;
                }
            }
            let r = |m: &Reconstruction| residual(m, o, &x).unwrap();
            let num = (r(&moved[0]) - r(&moved[1])) / (2.0 * h);
            let ana = lin.jc.column(k);
            assert!((num - ana).norm() < 1e-4 * (1.0 + ana.norm()), "pose column {k}: {num} vs {ana}");
        }
        // Point columns.
        for k in 0..3 {
            let (mut a, mut b) = (x, x);
            a[k] += h;
            b[k] -= h;
            let num = (residual(&rec, o, &a).unwrap() - residual(&rec, o, &b).unwrap()) / (2.0 * h);
            assert!((num - lin.jp.column(k)).norm() < 1e-4 * (1.0 + num.norm()), "point column {k}");
        }
    }

    #[test]
    fn noisy_problem_converges_to_the_truth_within_the_noise() {
        // 0.5 px noise on 20 cameras and 2,000 points: poses come back to well under 0.05°.
        const ROTATION_DEG: f64 = 0.05;
        let options = SyntheticOptions { cameras: 20, points: 2000, pixel_noise: 0.5, ..Default::default() };
        let (mut rec, truth) = synthetic_problem(&options);
        let mut config = BundleConfig::global(&rec);
        // Hold the first pose and the second's translation as in the truth: the gauge matches.
        config.constant_translation = vec![(1, 0), (1, 1), (1, 2)];
        rec.images[1].cam_from_world = truth.images[1].cam_from_world;
        let summary =
            super::super::bundle_adjust(&mut rec, &config, &super::super::BundleOptions::default()).unwrap();
        assert!(summary.final_rms_px < 0.75 && summary.final_rms_px > 0.3, "{summary:?}");
        for (a, b) in rec.images.iter().zip(&truth.images) {
            let e =
                a.cam_from_world.unwrap().rotation.angle_to(&b.cam_from_world.unwrap().rotation).to_degrees();
            assert!(e < ROTATION_DEG, "{}: {e}°", a.name);
        }
    }
}
