//! Tag geometry on the floor and the tag36h11 layout.
//!
//! A tag's own frame is the AprilTag C library's: x right, y down in the printed tag, z into it.
//! The detector returns the corners p0 = (−s, +s), p1 = (+s, +s), p2 = (+s, −s), p3 = (−s, −s)
//! (half side s) in that frame, so the tag's +x axis is ((p1 + p2) − (p0 + p3)) / 2. A tag lying
//! face up with its +x axis at yaw ψ in W has its printed "down" (+y) at ψ − 90°: seen from above,
//! the print is not mirrored. A tag's size is the width across its black border, as in AprilTag.

use crate::tag36h11;

/// World corners (x, y) of a face-up tag centred at (x, y) with its +x axis at `yaw`, in the
/// detector's order.
pub fn corners(x: f64, y: f64, yaw: f64, size: f64) -> [[f64; 2]; 4] {
    let h = size / 2.0;
    [(-h, h), (h, h), (h, -h), (-h, -h)].map(|(tx, ty)| to_world(x, y, yaw, tx, ty))
}

/// The world point of tag-frame coordinates (tx, ty).
pub fn to_world(x: f64, y: f64, yaw: f64, tx: f64, ty: f64) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [x + tx * c + ty * s, y + tx * s - ty * c]
}

/// Tag-frame coordinates of the world point (px, py).
pub fn to_tag(x: f64, y: f64, yaw: f64, px: f64, py: f64) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    let (dx, dy) = (px - x, py - y);
    [dx * c + dy * s, dx * s - dy * c]
}

/// Centre and +x heading of a tag from its four corners in W (any frame in which the corners
/// are not mirrored).
pub fn centre_and_heading(q: &[[f64; 2]; 4]) -> ([f64; 2], f64) {
    let centre = [
        (q[0][0] + q[1][0] + q[2][0] + q[3][0]) / 4.0,
        (q[0][1] + q[1][1] + q[2][1] + q[3][1]) / 4.0,
    ];
    let hx = (q[1][0] + q[2][0]) - (q[0][0] + q[3][0]);
    let hy = (q[1][1] + q[2][1]) - (q[0][1] + q[3][1]);
    (centre, hy.atan2(hx))
}

/// The 10 × 10 cells of tag36h11 number `id`, row by row from the top of the print (true =
/// white), or `None` for an id the family lacks.
pub fn cells(id: u32) -> Option<[[bool; 10]; 10]> {
    let code = *tag36h11::CODES.get(id as usize)?;
    let mut c = [[false; 10]; 10];
    for i in 0..10 {
        // The white ring outside the black border.
        c[0][i] = true;
        c[9][i] = true;
        c[i][0] = true;
        c[i][9] = true;
    }
    let border = (tag36h11::TOTAL_WIDTH - tag36h11::WIDTH_AT_BORDER) / 2;
    for i in 0..tag36h11::NBITS {
        if code & (1u64 << (tag36h11::NBITS - i - 1)) != 0 {
            let row = tag36h11::BIT_Y[i] as usize + border;
            let col = tag36h11::BIT_X[i] as usize + border;
            c[row][col] = true;
        }
    }
    Some(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_heading_and_frames_agree() {
        for yaw in [0.0, 0.7, 2.9, -1.2, -3.0] {
            let q = corners(1.0, -2.0, yaw, 0.2);
            let (c, h) = centre_and_heading(&q);
            assert!((c[0] - 1.0).abs() < 1e-12 && (c[1] + 2.0).abs() < 1e-12);
            assert!(interfaces::angle::wrap(h - yaw).abs() < 1e-12);
            let t = to_tag(1.0, -2.0, yaw, q[0][0], q[0][1]);
            assert!((t[0] + 0.1).abs() < 1e-12 && (t[1] - 0.1).abs() < 1e-12);
        }
        // Yaw 0: p0 is the bottom-left corner of the print seen from above (y up in W).
        let q = corners(0.0, 0.0, 0.0, 2.0);
        assert_eq!(q[0], [-1.0, -1.0]);
        assert_eq!(q[2], [1.0, 1.0]);
    }

    #[test]
    fn tag_zero_has_the_family_layout() {
        let c = cells(0).unwrap();
        // Black border ring inside the white ring.
        for i in 1..9 {
            assert!(!c[1][i] && !c[8][i] && !c[i][1] && !c[i][8]);
        }
        // 0x0000000d7e00984b: bit 0 (MSB of 36) is 1 at cell (x 1, y 1) + border.
        assert!(c[2][2]);
        assert!(cells(587).is_none());
        let ones: usize = c[2..8]
            .iter()
            .map(|r| r[2..8].iter().filter(|&&b| b).count())
            .sum();
        assert_eq!(ones as u32, tag36h11::CODES[0].count_ones());
    }
}
