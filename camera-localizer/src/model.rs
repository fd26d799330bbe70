//! The camera model: a pinhole with Brown–Conrady distortion (OpenCV's `plumb_bob`: k1, k2, p1,
//! p2, k3) and its pose over the floor.
//!
//! Frames: the world W is on the floor, right-handed, z up, metres. The camera frame is OpenCV's:
//! x right, y down, z along the optical axis. Pixels are x right, y down, with the centre of the
//! top-left pixel at (0, 0) as in OpenCV. `Extrinsics` maps W to the camera: X_c = R X_w + t.

use nalgebra::{Matrix3, Vector3};

/// Intrinsics of one resolution.
#[derive(Debug, Clone, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// k1, k2, p1, p2, k3.
    pub dist: [f64; 5],
}

impl Intrinsics {
    /// Distorted normalised coordinates of the undistorted normalised point (x, y) (OpenCV's
    /// model).
    pub fn distort(&self, x: f64, y: f64) -> [f64; 2] {
        let [k1, k2, p1, p2, k3] = self.dist;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        [
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        ]
    }

    /// Pixel of the undistorted normalised point (x, y).
    pub fn to_pixel(&self, x: f64, y: f64) -> [f64; 2] {
        let [xd, yd] = self.distort(x, y);
        [self.fx * xd + self.cx, self.fy * yd + self.cy]
    }

    /// Undistorted normalised point of a pixel: the Brown–Conrady model inverted by Newton's
    /// method on the two equations (a fixed-point iteration stalls near the image corners of
    /// wide lenses). `None` if it does not converge, which only happens far outside the image.
    pub fn undistort(&self, px: [f64; 2]) -> Option<[f64; 2]> {
        let target = [(px[0] - self.cx) / self.fx, (px[1] - self.cy) / self.fy];
        let mut p = target;
        for _ in 0..50 {
            let d = self.distort(p[0], p[1]);
            let r = [d[0] - target[0], d[1] - target[1]];
            if r[0].abs() < 1e-14 && r[1].abs() < 1e-14 {
                return Some(p);
            }
            // Jacobian by central differences: the model is smooth and cheap.
            let h = 1e-7;
            let dx = self.distort(p[0] + h, p[1]);
            let dx_ = self.distort(p[0] - h, p[1]);
            let dy = self.distort(p[0], p[1] + h);
            let dy_ = self.distort(p[0], p[1] - h);
            let j = [
                [(dx[0] - dx_[0]) / (2.0 * h), (dy[0] - dy_[0]) / (2.0 * h)],
                [(dx[1] - dx_[1]) / (2.0 * h), (dy[1] - dy_[1]) / (2.0 * h)],
            ];
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if !det.is_finite() || det.abs() < 1e-12 {
                return None;
            }
            p[0] -= (j[1][1] * r[0] - j[0][1] * r[1]) / det;
            p[1] -= (-j[1][0] * r[0] + j[0][0] * r[1]) / det;
        }
        let d = self.distort(p[0], p[1]);
        ((d[0] - target[0]).abs() < 1e-9 && (d[1] - target[1]).abs() < 1e-9).then_some(p)
    }
}

/// The camera's pose: X_c = R X_w + t.
#[derive(Debug, Clone, PartialEq)]
pub struct Extrinsics {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Extrinsics {
    /// A camera at `position` looking at `target`, with the world direction `up` appearing
    /// towards the top of the image.
    pub fn look_at(
        position: Vector3<f64>,
        target: Vector3<f64>,
        up: Vector3<f64>,
    ) -> Option<Extrinsics> {
        let z = (target - position).try_normalize(1e-12)?;
        // The image's y axis points down, i.e. against `up` projected on the image plane.
        let y = -(up - z * up.dot(&z)).try_normalize(1e-12)?;
        let x = y.cross(&z);
        let rotation = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
        Some(Extrinsics {
            translation: -(rotation * position),
            rotation,
        })
    }

    /// The camera centre in W.
    pub fn centre(&self) -> Vector3<f64> {
        -(self.rotation.transpose() * self.translation)
    }

    /// Pixel of the world point `p`; `None` behind the camera.
    pub fn project(&self, k: &Intrinsics, p: Vector3<f64>) -> Option<[f64; 2]> {
        let c = self.rotation * p + self.translation;
        (c.z > 1e-9).then(|| k.to_pixel(c.x / c.z, c.y / c.z))
    }

    /// Where the ray through pixel `px` meets the horizontal plane z = `height` (W), as in
    /// DESIGN's height correction: C + s·Rᵀ K⁻¹ [u v 1]ᵀ with s > 0.
    pub fn on_plane(&self, k: &Intrinsics, px: [f64; 2], height: f64) -> Option<[f64; 2]> {
        let n = k.undistort(px)?;
        self.ray_on_plane(n, height)
    }

    /// The same for an undistorted normalised point.
    pub fn ray_on_plane(&self, n: [f64; 2], height: f64) -> Option<[f64; 2]> {
        let c = self.centre();
        let d = self.rotation.transpose() * Vector3::new(n[0], n[1], 1.0);
        if d.z.abs() < 1e-12 {
            return None;
        }
        let s = (height - c.z) / d.z;
        (s > 0.0).then(|| [c.x + s * d.x, c.y + s * d.y])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lens() -> Intrinsics {
        Intrinsics {
            width: 640,
            height: 480,
            fx: 500.0,
            fy: 502.0,
            cx: 321.0,
            cy: 238.0,
            dist: [-0.28, 0.09, 0.001, -0.0007, -0.01],
        }
    }

    #[test]
    fn distortion_matches_a_hand_computed_point() {
        // x = 0.3, y = -0.2: r² = 0.13, radial = 1 - 0.28·0.13 + 0.09·0.0169 - 0.01·0.002197.
        let k = lens();
        let radial = 1.0 - 0.28 * 0.13 + 0.09 * 0.0169 - 0.01 * 0.002197;
        let xd = 0.3 * radial + 2.0 * 0.001 * 0.3 * -0.2 + -0.0007 * (0.13 + 2.0 * 0.09);
        let yd = -0.2 * radial + 0.001 * (0.13 + 2.0 * 0.04) + 2.0 * -0.0007 * 0.3 * -0.2;
        let [u, v] = k.to_pixel(0.3, -0.2);
        assert!((u - (500.0 * xd + 321.0)).abs() < 1e-12);
        assert!((v - (502.0 * yd + 238.0)).abs() < 1e-12);
    }

    #[test]
    fn undistort_inverts_distort_over_the_whole_image() {
        let k = lens();
        for u in (0..=640).step_by(40) {
            for v in (0..=480).step_by(40) {
                let px = [u as f64, v as f64];
                let n = k.undistort(px).expect("inside the image");
                let back = k.to_pixel(n[0], n[1]);
                assert!((back[0] - px[0]).abs() < 1e-8 && (back[1] - px[1]).abs() < 1e-8);
            }
        }
    }

    #[test]
    fn a_camera_looking_down_sees_the_floor_unmirrored_and_rays_come_back() {
        let k = lens();
        let e = Extrinsics::look_at(
            Vector3::new(1.0, 1.0, 2.5),
            Vector3::new(1.0, 1.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
        )
        .unwrap();
        assert!((e.centre() - Vector3::new(1.0, 1.0, 2.5)).norm() < 1e-12);
        assert!((e.rotation.determinant() - 1.0).abs() < 1e-12);
        // +y of the floor is up in the image, +x is right: seen from above, not mirrored.
        let o = e.project(&k, Vector3::new(1.0, 1.0, 0.0)).unwrap();
        let px = e.project(&k, Vector3::new(1.2, 1.0, 0.0)).unwrap();
        let py = e.project(&k, Vector3::new(1.0, 1.2, 0.0)).unwrap();
        assert!(px[0] > o[0] && (px[1] - o[1]).abs() < 1.0);
        assert!(py[1] < o[1] && (py[0] - o[0]).abs() < 1.0);
        for (x, y, h) in [(0.1, 1.7, 0.0), (1.9, 0.2, 0.4), (1.3, 1.1, 0.15)] {
            let p = e.project(&k, Vector3::new(x, y, h)).unwrap();
            let w = e.on_plane(&k, p, h).unwrap();
            assert!((w[0] - x).abs() < 1e-9 && (w[1] - y).abs() < 1e-9);
        }
    }
}
