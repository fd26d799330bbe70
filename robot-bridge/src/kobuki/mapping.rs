//! (v, w) <-> (speed, radius) of the Base Control command, as the official driver computes it
//! (kobuki_core DiffDrive::velocityCommands, wheel bias b = 0.23 m).

pub const BIAS: f64 = 0.23;
const EPS: f64 = 0.0001;

/// Saturate to the i16 range, then truncate toward zero (the driver's `bound()` and C++ cast).
fn bound(x: f64) -> i16 {
    if x.is_nan() {
        return 0;
    }
    x.clamp(-32768.0, 32767.0).trunc() as i16
}

/// (v m/s, w rad/s) -> (speed mm/s, radius mm). Non-finite input gives a stop.
pub fn velocity_to_base(v: f64, w: f64) -> (i16, i16) {
    if !(v.is_finite() && w.is_finite()) {
        return (0, 0);
    }
    if w.abs() < EPS {
        return (bound(1000.0 * v), 0);
    }
    let r = 1000.0 * v / w;
    if v.abs() < EPS || r.abs() <= 1.0 {
        return (bound(1000.0 * BIAS * w / 2.0), 1);
    }
    let speed = if r > 0.0 {
        (r + 500.0 * BIAS) * w
    } else {
        (r - 500.0 * BIAS) * w
    };
    (bound(speed), bound(r))
}

/// (speed, radius) -> (v, w): the inverse the simulated base applies (inferred from the
/// documented table; radius -1 is treated like +1).
pub fn base_to_velocity(speed: i16, radius: i16) -> (f64, f64) {
    let s = f64::from(speed);
    let r = f64::from(radius);
    match radius {
        0 => (s / 1000.0, 0.0),
        1 | -1 => (0.0, s / (500.0 * BIAS)),
        _ => {
            let w = if r > 0.0 {
                s / (r + 500.0 * BIAS)
            } else {
                s / (r - 500.0 * BIAS)
            };
            (w * r / 1000.0, w)
        }
    }
}

/// Wheel speeds (left, right) in m/s of a (v, w).
pub fn wheel_speeds(v: f64, w: f64) -> (f64, f64) {
    (v - w * BIAS / 2.0, v + w * BIAS / 2.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spec_examples() {
        assert_eq!(velocity_to_base(0.2, 0.0), (200, 0));
        assert_eq!(velocity_to_base(0.0, 1.0), (115, 1));
        assert_eq!(velocity_to_base(0.0, -1.0), (-115, 1));
        assert_eq!(velocity_to_base(-0.2, 0.0), (-200, 0));
        assert_eq!(velocity_to_base(0.2, 0.5), (257, 400));
        assert_eq!(velocity_to_base(0.2, -0.5), (257, -400));
        assert_eq!(velocity_to_base(0.0, 0.0), (0, 0));
        // |R| <= 1 mm counts as pure rotation; saturation and truncation toward zero.
        assert_eq!(velocity_to_base(0.0005, 1.0), (115, 1));
        assert_eq!(velocity_to_base(100.0, 0.0), (32767, 0));
        assert_eq!(velocity_to_base(-0.0015, 0.0), (-1, 0));
        assert_eq!(velocity_to_base(f64::NAN, 1.0), (0, 0));
    }

    #[test]
    fn inverse_recovers_the_command_to_a_millimetre() {
        for (v, w) in [
            (0.2, 0.5),
            (0.3, -0.8),
            (-0.25, 0.4),
            (0.5, 0.251),
            (0.0, 2.0),
            (0.4, 0.0),
        ] {
            let (s, r) = velocity_to_base(v, w);
            let (v2, w2) = base_to_velocity(s, r);
            assert!(
                (v2 - v).abs() < 2e-3 && (w2 - w).abs() < 1e-2,
                "{v},{w} -> {s},{r} -> {v2},{w2}"
            );
        }
    }
}
