//! Synthetic camera frames: tags on the floor and on the robots' top plates, seen through the
//! same camera model the localiser inverts (intrinsics, distortion, pose), with supersampling,
//! blur, noise and exposure. Each sample's ray is cast to the plane of every object under it
//! and the highest object wins, so a robot's plate hides the floor below it as a real one does.

use crate::frame::Gray;
use crate::model::{Extrinsics, Intrinsics};
use crate::tag;
use interfaces::rng::SplitMix64;
use nalgebra::Vector3;

/// A face-up tag, centre (x, y) at `height` with its +x axis at `yaw`.
#[derive(Debug, Clone, PartialEq)]
pub struct TagObject {
    pub id: u32,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub size: f64,
    pub height: f64,
}

/// A robot's round top plate, which carries its tag.
#[derive(Debug, Clone, PartialEq)]
pub struct Plate {
    pub x: f64,
    pub y: f64,
    pub radius: f64,
    pub height: f64,
}

/// What the camera sees.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scene {
    pub plates: Vec<Plate>,
    pub tags: Vec<TagObject>,
}

/// How the frame looks. Levels are in [0, 1] of the sensor's range before the gain.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Look {
    /// Samples per pixel along each axis (antialiasing).
    pub supersample: u32,
    /// Gaussian blur, standard deviation in pixels (0: none).
    pub blur_px: f64,
    /// Gaussian noise, standard deviation in grey levels of 255.
    pub noise: f64,
    /// Exposure gain: levels are multiplied by it, then clipped.
    pub gain: f64,
    pub floor: f64,
    pub plate: f64,
    pub black: f64,
    pub white: f64,
}

impl Default for Look {
    fn default() -> Self {
        Look {
            supersample: 3,
            blur_px: 0.5,
            noise: 0.0,
            gain: 1.0,
            floor: 0.55,
            plate: 0.3,
            black: 0.06,
            white: 0.94,
        }
    }
}

enum Item<'a> {
    Plate(&'a Plate),
    Tag(&'a TagObject, [[bool; 10]; 10]),
}

impl Item<'_> {
    fn height(&self) -> f64 {
        match self {
            Item::Plate(p) => p.height,
            Item::Tag(t, _) => t.height,
        }
    }

    /// World points on the item's outline, for its bounding box in the image.
    fn outline(&self) -> Vec<[f64; 2]> {
        match self {
            Item::Plate(p) => (0..24)
                .map(|i| {
                    let a = i as f64 * std::f64::consts::TAU / 24.0;
                    // The polygon's edges lie inside the circle: push the points out a little.
                    let r = p.radius * 1.02;
                    [p.x + r * a.cos(), p.y + r * a.sin()]
                })
                .collect(),
            Item::Tag(t, _) => {
                let outer = t.size * 10.0 / 8.0;
                let mut v = tag::corners(t.x, t.y, t.yaw, outer).to_vec();
                for i in 0..4 {
                    let (a, b) = (v[i], v[(i + 1) % 4]);
                    v.push([(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]);
                }
                v
            }
        }
    }

    /// The level at world point (x, y) of the item's plane, `None` outside it.
    fn level(&self, look: &Look, x: f64, y: f64) -> Option<f64> {
        match self {
            Item::Plate(p) => {
                ((x - p.x).powi(2) + (y - p.y).powi(2) <= p.radius * p.radius).then_some(look.plate)
            }
            Item::Tag(t, cells) => {
                let [tx, ty] = tag::to_tag(t.x, t.y, t.yaw, x, y);
                let cell = t.size / 8.0;
                let col = (tx / cell + 5.0).floor();
                let row = (ty / cell + 5.0).floor();
                if !(0.0..10.0).contains(&col) || !(0.0..10.0).contains(&row) {
                    return None;
                }
                Some(if cells[row as usize][col as usize] {
                    look.white
                } else {
                    look.black
                })
            }
        }
    }
}

/// Renders `scene`; `seed` draws the noise (the same seed gives the same frame).
pub fn render(
    k: &Intrinsics,
    e: &Extrinsics,
    scene: &Scene,
    look: &Look,
    seed: u64,
) -> Result<Gray, String> {
    let s = look.supersample.clamp(1, 8) as usize;
    let (w, h) = (k.width as usize, k.height as usize);
    let mut items: Vec<Item> = scene.plates.iter().map(Item::Plate).collect();
    for t in &scene.tags {
        let c =
            tag::cells(t.id).ok_or_else(|| format!("tag {} is not in tag36h11 (0..587)", t.id))?;
        items.push(Item::Tag(t, c));
    }
    // Lower first, so that higher ones paint over them; a plate before the tag on it.
    items.sort_by(|a, b| a.height().total_cmp(&b.height()));
    let (sw, sh) = (w * s, h * s);
    let mut samples = vec![look.floor; sw * sh];
    for item in &items {
        let z = item.height();
        let mut bb = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for p in item.outline() {
            if let Some([u, v]) = e.project(k, Vector3::new(p[0], p[1], z)) {
                bb = [bb[0].min(u), bb[1].min(v), bb[2].max(u), bb[3].max(v)];
            }
        }
        if !bb[0].is_finite() {
            continue;
        }
        let u0 = (bb[0] - 2.0).floor().max(0.0) as usize;
        let v0 = (bb[1] - 2.0).floor().max(0.0) as usize;
        let u1 = ((bb[2] + 2.0).ceil().max(0.0) as usize).min(w);
        let v1 = ((bb[3] + 2.0).ceil().max(0.0) as usize).min(h);
        for v in v0..v1 {
            for u in u0..u1 {
                for b in 0..s {
                    for a in 0..s {
                        // n-rooks sampling: the s² samples of a pixel have s² distinct
                        // x and y offsets, so an edge along the pixel grid is covered in
                        // steps of 1/s² of a pixel, not 1/s (which would move it by up to
                        // 1/(2s) px on every row alike).
                        let j = b * s + a;
                        let n = (s * s) as f64;
                        let px = [
                            u as f64 - 0.5 + (j as f64 + 0.5) / n,
                            v as f64 - 0.5 + (((j * (s + 1)) % (s * s)) as f64 + 0.5) / n,
                        ];
                        let Some([x, y]) = e.on_plane(k, px, z) else {
                            continue;
                        };
                        if let Some(l) = item.level(look, x, y) {
                            samples[(v * s + b) * sw + u * s + a] = l;
                        }
                    }
                }
            }
        }
    }
    let mut img: Vec<f64> = (0..w * h)
        .map(|i| {
            let (u, v) = (i % w, i / w);
            let mut sum = 0.0;
            for b in 0..s {
                let row = (v * s + b) * sw + u * s;
                sum += samples[row..row + s].iter().sum::<f64>();
            }
            sum / (s * s) as f64
        })
        .collect();
    if look.blur_px > 0.0 {
        img = blur(&img, w, h, look.blur_px);
    }
    let mut rng = SplitMix64::new(seed ^ 0x5eed_cafe_f00d_d00d);
    let data = img
        .iter()
        .map(|l| {
            let n = if look.noise > 0.0 {
                look.noise * rng.normal()
            } else {
                0.0
            };
            (l * look.gain * 255.0 + n).round().clamp(0.0, 255.0) as u8
        })
        .collect();
    Ok(Gray {
        width: k.width,
        height: k.height,
        data,
    })
}

/// Separable Gaussian blur with clamped edges.
fn blur(img: &[f64], w: usize, h: usize, sigma: f64) -> Vec<f64> {
    let r = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f64> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let norm: f64 = kernel.iter().sum();
    let pass = |src: &[f64], horizontal: bool| -> Vec<f64> {
        let mut out = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for (j, kv) in kernel.iter().enumerate() {
                    let d = j as isize - r;
                    let (sx, sy) = if horizontal {
                        ((x as isize + d).clamp(0, w as isize - 1) as usize, y)
                    } else {
                        (x, (y as isize + d).clamp(0, h as isize - 1) as usize)
                    };
                    acc += kv * src[sy * w + sx];
                }
                out[y * w + x] = acc / norm;
            }
        }
        out
    };
    let tmp = pass(img, true);
    pass(&tmp, false)
}
