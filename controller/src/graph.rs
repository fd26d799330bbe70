//! The communication graph: adjacency A = {a_ij}, Laplacian L, pinning G and M = L + G.

use crate::linalg;
use faer::Mat;
use interfaces::config::Scenario;

/// The topology in robot-index order (the order of `robots` in the scenario).
#[derive(Debug, Clone)]
pub struct Topology {
    pub adjacency: Mat<f64>,
    pub pinning: Vec<f64>,
    /// theta^r_ij for every ordered neighbour pair (0 where a_ij = 0).
    pub theta_r: Mat<f64>,
}

impl Topology {
    pub fn from_scenario(s: &Scenario) -> Topology {
        let n = s.n_robots();
        let index = s.robot_index();
        let mut adjacency = Mat::zeros(n, n);
        let mut theta_r = Mat::zeros(n, n);
        for e in &s.fleet.edges {
            if let (Some(&i), Some(&j)) = (index.get(&e.i), index.get(&e.j)) {
                adjacency[(i, j)] = 1.0;
                adjacency[(j, i)] = 1.0;
                theta_r[(i, j)] = e.theta_r.get();
                theta_r[(j, i)] = -e.theta_r.get();
            }
        }
        Topology {
            adjacency,
            pinning: s.robots.iter().map(|r| r.pinning.get()).collect(),
            theta_r,
        }
    }

    pub fn n(&self) -> usize {
        self.pinning.len()
    }

    /// L = D - A.
    pub fn laplacian(&self) -> Mat<f64> {
        let n = self.n();
        Mat::from_fn(n, n, |i, j| {
            if i == j {
                (0..n).map(|k| self.adjacency[(i, k)]).sum()
            } else {
                -self.adjacency[(i, j)]
            }
        })
    }

    /// M = L + G of (11).
    pub fn m(&self) -> Mat<f64> {
        &self.laplacian() + &linalg::diag(&self.pinning)
    }

    /// Eigenvalues lambda_i of M (symmetric for an undirected graph), ascending.
    pub fn eigenvalues_m(&self) -> Vec<f64> {
        linalg::sym_eigvals(&self.m())
    }
}

/// E_f of Section IV-B: sqrt(sum_i (sum_j a_ij |theta_i - theta_j - theta^r_ij|)^2), angles wrapped.
pub fn formation_error(topology: &Topology, theta: &[f64]) -> f64 {
    let n = theta.len();
    let mut total = 0.0;
    for i in 0..n {
        let mut s = 0.0;
        for j in 0..n {
            let a = topology.adjacency[(i, j)];
            if a != 0.0 {
                s += a * interfaces::angle::wrap(theta[i] - theta[j] - topology.theta_r[(i, j)])
                    .abs();
            }
        }
        total += s * s;
    }
    total.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn line_graph_with_identity_pinning() {
        // Path P4: Laplacian eigenvalues 2 - 2 cos(k pi / 4), k = 0..3; G = I adds 1.
        let mut adjacency = Mat::zeros(4, 4);
        for i in 0..3 {
            adjacency[(i, i + 1)] = 1.0;
            adjacency[(i + 1, i)] = 1.0;
        }
        let t = Topology {
            adjacency,
            pinning: vec![1.0; 4],
            theta_r: Mat::zeros(4, 4),
        };
        let ev = t.eigenvalues_m();
        for (k, l) in ev.iter().enumerate() {
            let expected = 3.0 - 2.0 * (k as f64 * PI / 4.0).cos();
            assert!((l - expected).abs() < 1e-12, "{ev:?}");
        }
        assert!((ev[3] - (3.0 + 2f64.sqrt())).abs() < 1e-12);
        assert_eq!(t.laplacian()[(1, 1)], 2.0);
    }
}
