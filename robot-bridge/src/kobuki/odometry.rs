//! Odometry from the Basic Sensor Data as the official stack computes it: encoder deltas with
//! 16-bit wrap, dt from the base's timestamp, pose integrated with the previous heading, and the
//! heading taken from the gyro by default (the wheel heading as an option).

use super::feedback::BasicSensorData;
use interfaces::angle::wrap;

/// tick -> rad as the driver uses it (its float literal).
pub const TICK_TO_RAD: f64 = 0.002_436_916_809_529_066;
pub const WHEEL_RADIUS: f64 = 0.035;
pub const BIAS: f64 = super::mapping::BIAS;

/// One odometry estimate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OdomSample {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    /// Linear and angular velocity over the last frame.
    pub v: f64,
    pub w: f64,
    pub left_encoder: u16,
    pub right_encoder: u16,
    /// Base timestamp (ms).
    pub timestamp: u16,
}

#[derive(Debug, Clone)]
pub struct Odometry {
    use_gyro: bool,
    last: Option<(u16, u16, u16)>,
    dt: f64,
    heading_offset: Option<f64>,
    pose: (f64, f64, f64),
}

impl Odometry {
    pub fn new(use_gyro_heading: bool) -> Odometry {
        Odometry {
            use_gyro: use_gyro_heading,
            last: None,
            dt: 0.02,
            heading_offset: None,
            pose: (0.0, 0.0, 0.0),
        }
    }

    /// Updates with one frame's Basic Sensor Data and, if present, its inertial (angle, rate)
    /// in 0.01 degree and 0.01 degree/s.
    pub fn update(&mut self, b: &BasicSensorData, inertial: Option<(i16, i16)>) -> OdomSample {
        let (dl, dr, dts) = match self.last {
            None => (0i16, 0i16, 0i16),
            Some((l, r, ts)) => (
                b.left_encoder.wrapping_sub(l) as i16,
                b.right_encoder.wrapping_sub(r) as i16,
                b.timestamp.wrapping_sub(ts) as i16,
            ),
        };
        self.last = Some((b.left_encoder, b.right_encoder, b.timestamp));
        if dts != 0 {
            self.dt = f64::from(dts) / 1000.0;
        }
        let (ql, qr) = (TICK_TO_RAD * f64::from(dl), TICK_TO_RAD * f64::from(dr));
        let ds = WHEEL_RADIUS * (ql + qr) / 2.0;
        let dth_wheels = wrap(WHEEL_RADIUS * (qr - ql) / BIAS);
        let (x, y, th) = self.pose;
        let x = x + ds * th.cos();
        let y = y + ds * th.sin();
        let (theta, w) = match (self.use_gyro, inertial) {
            (true, Some((angle, rate))) => {
                let heading = (f64::from(angle) / 100.0).to_radians();
                let offset = *self.heading_offset.get_or_insert(heading);
                (
                    wrap(heading - offset),
                    (f64::from(rate) / 100.0).to_radians(),
                )
            }
            _ => (wrap(th + dth_wheels), dth_wheels / self.dt),
        };
        self.pose = (x, y, theta);
        OdomSample {
            x,
            y,
            theta,
            v: ds / self.dt,
            w,
            left_encoder: b.left_encoder,
            right_encoder: b.right_encoder,
            timestamp: b.timestamp,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(ts: u16, l: u16, r: u16) -> BasicSensorData {
        BasicSensorData {
            timestamp: ts,
            left_encoder: l,
            right_encoder: r,
            ..BasicSensorData::default()
        }
    }

    #[test]
    fn the_specs_numeric_checks() {
        let mut o = Odometry::new(false);
        let first = o.update(&frame(0, 65530, 65533), None);
        assert_eq!((first.x, first.v), (0.0, 0.0));
        // +100/+100 ticks in 20 ms, across the 16-bit wrap: ds = 0.0085292 m, 0.4265 m/s.
        let s = o.update(
            &frame(20, 65530u16.wrapping_add(100), 65533u16.wrapping_add(100)),
            None,
        );
        assert!((s.x - 0.0085292).abs() < 1e-6, "{}", s.x);
        assert!((s.v - 0.4265).abs() < 1e-3);
        assert_eq!(s.theta, 0.0);
        // -100/+100 ticks: d theta = 0.074167 rad.
        let mut o = Odometry::new(false);
        o.update(&frame(0, 0, 0), None);
        let s = o.update(&frame(20, 65436, 100), None);
        assert!((s.theta - 0.074167).abs() < 1e-6, "{}", s.theta);
    }

    #[test]
    fn gyro_heading_overrides_and_starts_at_zero() {
        let mut o = Odometry::new(true);
        o.update(&frame(0, 0, 0), Some((9000, 0)));
        let s = o.update(&frame(20, 0, 0), Some((13500, 100)));
        assert!((s.theta - 45f64.to_radians()).abs() < 1e-12);
        assert!((s.w - 1f64.to_radians()).abs() < 1e-12);
    }
}
