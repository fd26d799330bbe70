//! The camera's pose over the floor from reference tags at surveyed positions.
//!
//! Every corner of every floor tag seen is a correspondence (world point, pixel). The pose
//! starts from the floor homography (DLT with Hartley normalisation on the undistorted corners;
//! [r1 r2 t] = λ K⁻¹H, orthonormalised) and is refined by Levenberg–Marquardt on the pixel
//! reprojection error through the full distortion model, so tags on blocks (height ≠ 0) are
//! exact too. Four tags are the least accepted: with three or fewer a single bad corner or a
//! mis-surveyed tag cannot be told from the camera's pose, and each tag's own error is reported.

use crate::config::{Calibration, Floor, TagFit};
use crate::detect::TagDetection;
use crate::model::{Extrinsics, Intrinsics};
use crate::tag;
use nalgebra::{DMatrix, Matrix3, Rotation3, Vector3};

/// The fewest floor tags a calibration uses.
pub const MIN_FLOOR_TAGS: usize = 4;

/// Why a calibration is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("{seen} floor tag(s) seen ({ids}); at least {MIN_FLOOR_TAGS} are needed, spread over the image")]
    TooFewTags { seen: usize, ids: String },
    #[error("floor tag {id} reprojects with {rms_px:.2} px RMS (limit {limit_px} px): its surveyed position, size or yaw is wrong, or it moved")]
    Reprojection { id: u32, rms_px: f64, limit_px: f64 },
    #[error("the floor tags fit only when each is turned by 180 degrees ({rms_px:.3} px RMS then): they were printed by a generator whose layout is turned from AprilRobotics' (OpenCV's aruco DICT_APRILTAG_36h11 is). Add pi to every floor tag's yaw in the floor file, and give robot tags from the same generator yaw = 3.14159")]
    TurnedLayout { rms_px: f64 },
    #[error("the floor tags give no camera pose ({0}): are they all on one line?")]
    Degenerate(String),
}

/// Calibrates from the detections of one or more frames. When the tags do not fit as surveyed
/// but fit with every one turned by 180 degrees, the error says so (tags printed by a
/// generator with a turned layout), rather than naming one tag.
pub fn calibrate(
    k: &Intrinsics,
    floor: &Floor,
    frames: &[Vec<TagDetection>],
    limit_px: f64,
) -> Result<Calibration, CalibrationError> {
    match calibrate_as_surveyed(k, floor, frames, limit_px) {
        Err(e @ CalibrationError::Reprojection { .. }) => {
            let mut turned = floor.clone();
            for t in &mut turned.tags {
                t.yaw += std::f64::consts::PI;
            }
            match calibrate_as_surveyed(k, &turned, frames, limit_px) {
                Ok(c) => Err(CalibrationError::TurnedLayout { rms_px: c.rms_px }),
                Err(_) => Err(e),
            }
        }
        other => other,
    }
}

fn calibrate_as_surveyed(
    k: &Intrinsics,
    floor: &Floor,
    frames: &[Vec<TagDetection>],
    limit_px: f64,
) -> Result<Calibration, CalibrationError> {
    // (tag id, world point, pixel)
    let mut pts: Vec<(u32, Vector3<f64>, [f64; 2])> = Vec::new();
    let mut seen = std::collections::BTreeMap::<u32, usize>::new();
    for dets in frames {
        for d in dets {
            let Some(t) = floor.tags.iter().find(|t| t.id == d.id) else {
                continue;
            };
            // A floor id seen twice in a frame is a mis-decode or a second print: skip both.
            if dets.iter().filter(|o| o.id == d.id).count() > 1 {
                continue;
            }
            *seen.entry(t.id).or_default() += 1;
            for (w, px) in tag::corners(t.x, t.y, t.yaw, t.size).iter().zip(d.corners) {
                pts.push((t.id, Vector3::new(w[0], w[1], t.height), px));
            }
        }
    }
    if seen.len() < MIN_FLOOR_TAGS {
        return Err(CalibrationError::TooFewTags {
            seen: seen.len(),
            ids: if seen.is_empty() {
                "none".into()
            } else {
                seen.keys()
                    .map(|i| i.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            },
        });
    }
    let (e, tags, all) = fit(k, &pts, &seen)?;
    if let Some(worst) = tags
        .iter()
        .filter(|t| t.rms_px.is_nan() || t.rms_px > limit_px)
        .max_by(|a, b| a.rms_px.total_cmp(&b.rms_px))
    {
        // A least-squares fit spreads one bad tag's error over all of them: name the tag
        // without which the others fit, if there is one (leave-one-out, five tags or more).
        let mut culprit = (worst.id, worst.rms_px);
        if seen.len() > MIN_FLOOR_TAGS {
            let mut best = f64::INFINITY;
            for &id in seen.keys() {
                let rest: Vec<_> = pts.iter().filter(|p| p.0 != id).cloned().collect();
                let mut others = seen.clone();
                others.remove(&id);
                if let Ok((e2, fits, _)) = fit(k, &rest, &others) {
                    let m = fits.iter().map(|t| t.rms_px).fold(0.0, f64::max);
                    if m <= limit_px && m < best {
                        best = m;
                        let own: Vec<f64> = pts
                            .iter()
                            .filter(|p| p.0 == id)
                            .map(|(_, w, px)| reprojection(k, &e2, w, px))
                            .collect();
                        culprit = (id, rms(&own));
                    }
                }
            }
        }
        return Err(CalibrationError::Reprojection {
            id: culprit.0,
            rms_px: culprit.1,
            limit_px,
        });
    }
    let c = e.centre();
    Ok(Calibration {
        rotation: [0, 1, 2].map(|i| [0, 1, 2].map(|j| e.rotation[(i, j)])),
        translation: [e.translation.x, e.translation.y, e.translation.z],
        camera_position: [c.x, c.y, c.z],
        rms_px: rms(&all),
        frames: frames.len(),
        tags,
    })
}

type Points = [(u32, Vector3<f64>, [f64; 2])];

/// The pose from the correspondences, with each tag's reprojection errors.
fn fit(
    k: &Intrinsics,
    pts: &Points,
    seen: &std::collections::BTreeMap<u32, usize>,
) -> Result<(Extrinsics, Vec<TagFit>, Vec<f64>), CalibrationError> {
    let e = refine(k, pts, initial_pose(k, pts)?);
    let mut tags = Vec::new();
    let mut all = Vec::new();
    for (&id, &n) in seen {
        let errs: Vec<f64> = pts
            .iter()
            .filter(|p| p.0 == id)
            .map(|(_, w, px)| reprojection(k, &e, w, px))
            .collect();
        all.extend(&errs);
        tags.push(TagFit {
            id,
            seen: n,
            rms_px: rms(&errs),
            max_px: errs.iter().cloned().fold(0.0, f64::max),
        });
    }
    Ok((e, tags, all))
}

fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
}

fn reprojection(k: &Intrinsics, e: &Extrinsics, w: &Vector3<f64>, px: &[f64; 2]) -> f64 {
    e.project(k, *w).map_or(f64::INFINITY, |p| {
        ((p[0] - px[0]).powi(2) + (p[1] - px[1]).powi(2)).sqrt()
    })
}

/// Hartley normalisation: (scale, mean) so that the points have mean 0 and mean distance √2.
fn normaliser(p: &[[f64; 2]]) -> (f64, [f64; 2]) {
    let n = p.len() as f64;
    let m = [
        p.iter().map(|q| q[0]).sum::<f64>() / n,
        p.iter().map(|q| q[1]).sum::<f64>() / n,
    ];
    let d = p
        .iter()
        .map(|q| ((q[0] - m[0]).powi(2) + (q[1] - m[1]).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    (std::f64::consts::SQRT_2 / d.max(1e-12), m)
}

/// The pose from the homography of the floor (at the tags' mean height) to the undistorted
/// normalised image.
fn initial_pose(k: &Intrinsics, pts: &Points) -> Result<Extrinsics, CalibrationError> {
    let deg = |s: &str| CalibrationError::Degenerate(s.to_owned());
    let h0 = pts.iter().map(|p| p.1.z).sum::<f64>() / pts.len() as f64;
    let world: Vec<[f64; 2]> = pts.iter().map(|p| [p.1.x, p.1.y]).collect();
    let image: Vec<[f64; 2]> = pts
        .iter()
        .map(|p| {
            k.undistort(p.2)
                .ok_or_else(|| deg("a corner outside the lens model"))
        })
        .collect::<Result<_, _>>()?;
    let (sw, mw) = normaliser(&world);
    let (si, mi) = normaliser(&image);
    let mut a = DMatrix::<f64>::zeros(2 * pts.len(), 9);
    for (r, (w, i)) in world.iter().zip(&image).enumerate() {
        let (x, y) = ((w[0] - mw[0]) * sw, (w[1] - mw[1]) * sw);
        let (u, v) = ((i[0] - mi[0]) * si, (i[1] - mi[1]) * si);
        let rows = [
            [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u],
            [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v],
        ];
        for (j, row) in rows.iter().enumerate() {
            for c in 0..9 {
                a[(2 * r + j, c)] = row[c];
            }
        }
    }
    // The null vector of A: the eigenvector of AᵀA with the smallest eigenvalue.
    let ata = a.transpose() * &a;
    let eig = ata.symmetric_eigen();
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))
        .ok_or_else(|| deg("no points"))?;
    let h = eig.eigenvectors.column(imin);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    // Undo the normalisations: H = Ti⁻¹ Hn Tw.
    let tw = Matrix3::new(sw, 0.0, -sw * mw[0], 0.0, sw, -sw * mw[1], 0.0, 0.0, 1.0);
    let ti_inv = Matrix3::new(1.0 / si, 0.0, mi[0], 0.0, 1.0 / si, mi[1], 0.0, 0.0, 1.0);
    let hm = ti_inv * hn * tw;
    let (h1, h2, h3) = (hm.column(0), hm.column(1), hm.column(2));
    let norm = (h1.norm() + h2.norm()) / 2.0;
    if norm.is_nan() || norm <= 1e-12 {
        return Err(deg("a zero homography"));
    }
    // The sign that puts the points in front of the camera.
    let mut lambda = 1.0 / norm;
    let depth: f64 = world
        .iter()
        .map(|w| (hm * Vector3::new(w[0], w[1], 1.0)).z)
        .sum();
    if depth < 0.0 {
        lambda = -lambda;
    }
    let r1 = h1 * lambda;
    let r2 = h2 * lambda;
    let r3 = r1.cross(&r2);
    let m = Matrix3::from_columns(&[r1.into_owned(), r2.into_owned(), r3]);
    let svd = m.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Err(deg("SVD failed"));
    };
    let mut r = u * vt;
    if r.determinant() < 0.0 {
        return Err(deg("a mirrored pose"));
    }
    if !r.iter().all(|x| x.is_finite()) {
        r = Matrix3::identity();
    }
    let t_plane = h3 * lambda;
    // The homography is of the plane z = h0: t = t' − h0·r3.
    let translation = t_plane.into_owned() - r.column(2) * h0;
    Ok(Extrinsics {
        rotation: r,
        translation,
    })
}

/// Levenberg–Marquardt on the pixel reprojection error over (rotation increment, t).
fn refine(k: &Intrinsics, pts: &Points, e0: Extrinsics) -> Extrinsics {
    let apply = |e: &Extrinsics, d: &[f64]| Extrinsics {
        rotation: Rotation3::new(Vector3::new(d[0], d[1], d[2])).matrix() * e.rotation,
        translation: e.translation + Vector3::new(d[3], d[4], d[5]),
    };
    let residuals = |e: &Extrinsics| -> Vec<f64> {
        pts.iter()
            .flat_map(|(_, w, px)| match e.project(k, *w) {
                Some(p) => [p[0] - px[0], p[1] - px[1]],
                None => [1e6, 1e6],
            })
            .collect()
    };
    let cost = |r: &[f64]| r.iter().map(|x| x * x).sum::<f64>();
    let mut e = e0;
    let mut r = residuals(&e);
    let mut c = cost(&r);
    let mut mu = 1e-3;
    for _ in 0..100 {
        let n = r.len();
        let mut jac = DMatrix::<f64>::zeros(n, 6);
        for j in 0..6 {
            let mut d = [0.0; 6];
            let step = if j < 3 {
                1e-7
            } else {
                1e-7 * (1.0 + e.translation.norm())
            };
            d[j] = step;
            let rp = residuals(&apply(&e, &d));
            d[j] = -step;
            let rm = residuals(&apply(&e, &d));
            for i in 0..n {
                jac[(i, j)] = (rp[i] - rm[i]) / (2.0 * step);
            }
        }
        let rv = nalgebra::DVector::from_vec(r.clone());
        let jtj = jac.transpose() * &jac;
        let g = jac.transpose() * rv;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for i in 0..6 {
                a[(i, i)] += mu * (1.0 + jtj[(i, i)]);
            }
            let Some(step) = a.lu().solve(&(-&g)) else {
                mu *= 10.0;
                continue;
            };
            let cand = apply(&e, step.as_slice());
            let rc = residuals(&cand);
            let cc = cost(&rc);
            if cc < c {
                let done = (c - cc) < 1e-12 * c.max(1e-12) || step.norm() < 1e-12;
                e = cand;
                r = rc;
                c = cc;
                mu = (mu / 10.0).max(1e-12);
                improved = !done;
                break;
            }
            mu *= 10.0;
        }
        if !improved {
            break;
        }
    }
    e
}
