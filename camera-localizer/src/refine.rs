//! Sub-pixel edges: each side of a detected tag is re-found along its normals (the centroid of
//! the rise from the black border to the white ring, from bilinear samples), the
//! points are undistorted and fitted with a line, and the corners are the lines' intersections.
//!
//! Why: the library's own edge refinement is biased by a few tenths of a pixel on edges that
//! lie along the pixel grid (measured on rendered tags: 0.6 to 0.8 degree of heading on 40 px
//! tags at headings near 0 or 180 degrees); fitting in undistorted coordinates also takes the
//! lens's curvature out of the sides.

use crate::detect::{TagDetection, TagDetector};
use crate::frame::Gray;
use crate::model::Intrinsics;

fn sample(g: &Gray, x: f64, y: f64) -> Option<f64> {
    let (w, h) = (g.width as usize, g.height as usize);
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f64 && y <= (h - 1) as f64) {
        return None;
    }
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let p = |xx: usize, yy: usize| f64::from(g.data[yy * w + xx]);
    Some(
        p(x0, y0) * (1.0 - fx) * (1.0 - fy)
            + p(x1, y0) * fx * (1.0 - fy)
            + p(x0, y1) * (1.0 - fx) * fy
            + p(x1, y1) * fx * fy,
    )
}

/// Total least squares line through points: (centroid, unit direction).
fn fit_line(p: &[[f64; 2]]) -> Option<([f64; 2], [f64; 2])> {
    let n = p.len() as f64;
    let c = [
        p.iter().map(|q| q[0]).sum::<f64>() / n,
        p.iter().map(|q| q[1]).sum::<f64>() / n,
    ];
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for q in p {
        let (dx, dy) = (q[0] - c[0], q[1] - c[1]);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    // The principal axis of the scatter.
    let a = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let d = [a.cos(), a.sin()];
    (sxx + syy > 0.0).then_some((c, d))
}

fn intersect(a: ([f64; 2], [f64; 2]), b: ([f64; 2], [f64; 2])) -> Option<[f64; 2]> {
    let (p, r) = a;
    let (q, s) = b;
    let den = r[0] * s[1] - r[1] * s[0];
    if den.abs() < 1e-9 {
        return None;
    }
    let t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / den;
    Some([p[0] + t * r[0], p[1] + t * r[1]])
}

/// The detection's corners re-fitted on the image; `None` where an edge is too weak or short.
pub fn refine(g: &Gray, k: &Intrinsics, d: &TagDetection) -> Option<[[f64; 2]; 4]> {
    let c = d.corners;
    let centre = [
        c.iter().map(|p| p[0]).sum::<f64>() / 4.0,
        c.iter().map(|p| p[1]).sum::<f64>() / 4.0,
    ];
    let mut lines = Vec::with_capacity(4);
    for i in 0..4 {
        let (a, b) = (c[i], c[(i + 1) % 4]);
        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
        let len = (ex * ex + ey * ey).sqrt();
        if len < 8.0 {
            return None;
        }
        let mut n = [-ey / len, ex / len];
        let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
        if n[0] * (mid[0] - centre[0]) + n[1] * (mid[1] - centre[1]) < 0.0 {
            n = [-n[0], -n[1]];
        }
        // Stay within one cell (side / 8) on either side: inside is the black border, outside
        // the white ring.
        let reach = (0.8 * len / 8.0).min(2.5);
        let steps = (reach / 0.25).floor() as i32;
        let count = len.floor() as i32;
        let mut pts = Vec::new();
        for j in 0..count {
            let t = 0.12 + 0.76 * (j as f64 + 0.5) / count as f64;
            let p = [a[0] + t * ex, a[1] + t * ey];
            let prof: Option<Vec<f64>> = (-steps..=steps)
                .map(|s| {
                    let o = f64::from(s) * 0.25;
                    sample(g, p[0] + o * n[0], p[1] + o * n[1])
                })
                .collect();
            let Some(prof) = prof else { continue };
            let (lo, hi) = (prof[0], prof[prof.len() - 1]);
            if hi - lo < 12.0 {
                continue;
            }
            // The centroid of the profile's rise: exact for an area-sampled step under any
            // symmetric blur, where a mid-level crossing is biased by the edge's sub-pixel
            // phase (which is the same all along an edge that lies on the pixel grid).
            let rise: Vec<f64> = prof.windows(2).map(|w| w[1] - w[0]).collect();
            let top = rise.iter().cloned().fold(0.0, f64::max);
            let (mut sw, mut sp) = (0.0, 0.0);
            for (i, r) in rise.iter().enumerate() {
                let w = (r - 0.1 * top).max(0.0);
                sw += w;
                sp += w * ((i as f64 + 0.5) - f64::from(steps)) * 0.25;
            }
            if sw <= 0.0 {
                continue;
            }
            let off = sp / sw;
            if let Some(u) = k.undistort([p[0] + off * n[0], p[1] + off * n[1]]) {
                pts.push(u);
            }
        }
        if pts.len() < 4 {
            return None;
        }
        lines.push(fit_line(&pts)?);
    }
    let mut out = [[0.0; 2]; 4];
    for j in 0..4 {
        let u = intersect(lines[(j + 3) % 4], lines[j])?;
        out[j] = k.to_pixel(u[0], u[1]);
        // A refined corner far from the detector's is a failed fit, not a better corner.
        if (out[j][0] - c[j][0]).hypot(out[j][1] - c[j][1]) > 2.0 {
            return None;
        }
    }
    Some(out)
}

/// A detector whose corners are refined with `refine` (the detector's own where that fails).
pub struct Refined<D> {
    pub inner: D,
    pub intrinsics: Intrinsics,
}

impl<D> std::fmt::Debug for Refined<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Refined")
    }
}

impl<D: TagDetector> TagDetector for Refined<D> {
    fn detect(&mut self, image: &Gray) -> Vec<TagDetection> {
        let mut d = self.inner.detect(image);
        for t in &mut d {
            if let Some(c) = refine(image, &self.intrinsics, t) {
                t.corners = c;
            }
        }
        d
    }
}
