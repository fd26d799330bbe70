//! Angle conventions: radians, wrapped to (-pi, pi].

use std::f64::consts::PI;

/// Wraps an angle to (-pi, pi].
pub fn wrap(a: f64) -> f64 {
    if !a.is_finite() {
        return a;
    }
    let mut r = a.rem_euclid(2.0 * PI); // [0, 2pi)
    if r > PI {
        r -= 2.0 * PI;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_into_half_open_interval() {
        assert_eq!(wrap(PI), PI);
        assert_eq!(wrap(-PI), PI);
        assert!((wrap(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap(-7.0 * PI / 4.0) - PI / 4.0).abs() < 1e-12);
        assert!((wrap(0.3) - 0.3).abs() < 1e-15);
        assert!(wrap(f64::NAN).is_nan());
    }
}
