//! A certified design as the online controller uses it: the gains and matrices that the offline
//! design (the `design` crate, `design` command) wrote to design.json, checked against the
//! scenario the controller runs. Reading it needs no SDP solver and no BLAS.

use crate::graph::Topology;
use crate::linalg::diag;
use crate::model::ErrorModel;
use faer::Mat;
use interfaces::config::Scenario;
use serde_json::Value;

/// Everything the online section takes from the offline design.
#[derive(Debug, Clone)]
pub struct Certified {
    pub model: ErrorModel,
    pub q: Mat<f64>,
    pub r: Mat<f64>,
    pub topology: Topology,
    /// Terminal gain K of (15).
    pub k: Mat<f64>,
    /// DIE gain H of (10).
    pub h: Mat<f64>,
    /// Terminal set E_tcs = {x'P3x <= 1} and terminal penalty P4 of the designed method.
    pub p3: Mat<f64>,
    pub p4: Mat<f64>,
    /// CM1's plain Lyapunov P4 and its largest input-admissible level set.
    pub cm1_p3: Mat<f64>,
    pub cm1_p4: Mat<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum CertifiedError {
    #[error("{file}: not a design.json: {source}")]
    Json {
        file: String,
        #[source]
        source: serde_json::Error,
    },
    #[error("{file}: field `{field}`: {why}")]
    Field {
        file: String,
        field: String,
        why: String,
    },
    #[error("{file} was made from scenario `{design_name}` (digest {design_digest}), but the scenario given is `{scenario_name}` (digest {scenario_digest}); run `design` on this scenario")]
    OtherScenario {
        file: String,
        design_name: String,
        design_digest: String,
        scenario_name: String,
        scenario_digest: String,
    },
    #[error(
        "{file}: the design is not certified (failing: {failing}); a controller does not run it"
    )]
    NotCertified { file: String, failing: String },
}

/// The error model, weights and topology of a scenario (what the design derives from it too).
fn from_scenario(s: &Scenario) -> (ErrorModel, Mat<f64>, Mat<f64>, Topology) {
    let (v_v, w_v) = s.reference.velocities();
    let model = ErrorModel::eq5(s.sampling_period.get(), v_v, w_v);
    let q = diag(&s.design.q.map(|x| x.get()));
    let r = diag(&s.design.r.map(|x| x.get()));
    (model, q, r, Topology::from_scenario(s))
}

impl Certified {
    /// From matrices in hand (the offline design, in the same process).
    pub fn new(
        s: &Scenario,
        k: Mat<f64>,
        h: Mat<f64>,
        p3: Mat<f64>,
        p4: Mat<f64>,
        cm1_p3: Mat<f64>,
        cm1_p4: Mat<f64>,
    ) -> Certified {
        let (model, q, r, topology) = from_scenario(s);
        Certified {
            model,
            q,
            r,
            topology,
            k,
            h,
            p3,
            p4,
            cm1_p3,
            cm1_p4,
        }
    }

    /// Reads design.json (`text`, from `file`) for scenario `s`: refuses a design made from
    /// another scenario (by digest) and one whose certificates did not all pass.
    pub fn from_design_json(
        s: &Scenario,
        text: &str,
        file: &str,
    ) -> Result<Certified, CertifiedError> {
        let v: Value = serde_json::from_str(text).map_err(|source| CertifiedError::Json {
            file: file.into(),
            source,
        })?;
        let field = |name: &str, why: &str| CertifiedError::Field {
            file: file.into(),
            field: name.into(),
            why: why.into(),
        };
        let design_digest = v["scenario_digest"].as_str().ok_or_else(|| {
            field(
                "scenario_digest",
                "missing (a design.json older than this version?)",
            )
        })?;
        if design_digest != s.digest() {
            return Err(CertifiedError::OtherScenario {
                file: file.into(),
                design_name: v["scenario"].as_str().unwrap_or("?").into(),
                design_digest: design_digest.into(),
                scenario_name: s.name.clone(),
                scenario_digest: s.digest(),
            });
        }
        if v["all_certificates_passed"] != Value::Bool(true) {
            let failing: Vec<String> = v["certificates"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter(|c| c["passed"] != Value::Bool(true))
                        .filter_map(|c| c["name"].as_str().map(str::to_owned))
                        .collect()
                })
                .unwrap_or_default();
            return Err(CertifiedError::NotCertified {
                file: file.into(),
                failing: if failing.is_empty() {
                    "`all_certificates_passed` is not true".into()
                } else {
                    failing.join(", ")
                },
            });
        }
        let matrix =
            |path: &[&str], rows: usize, cols: usize| -> Result<Mat<f64>, CertifiedError> {
                let name = path.join(".");
                let mut node = &v;
                for p in path {
                    node = &node[*p];
                }
                let bad = |why: String| field(&name, &why);
                let r = node
                    .as_array()
                    .ok_or_else(|| bad("missing or not an array of rows".into()))?;
                if r.len() != rows {
                    return Err(bad(format!("{} rows, expected {rows}", r.len())));
                }
                let mut m = Mat::zeros(rows, cols);
                for (i, row) in r.iter().enumerate() {
                    let row = row
                        .as_array()
                        .filter(|row| row.len() == cols)
                        .ok_or_else(|| bad(format!("row {i} is not {cols} numbers")))?;
                    for (j, x) in row.iter().enumerate() {
                        m[(i, j)] = x.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
                            bad(format!("entry ({i}, {j}) is not a finite number"))
                        })?;
                    }
                }
                Ok(m)
            };
        Ok(Certified::new(
            s,
            matrix(&["K"], 2, 3)?,
            matrix(&["H"], 3, 3)?,
            matrix(&["P3"], 3, 3)?,
            matrix(&["P4"], 3, 3)?,
            matrix(&["cm1", "P3"], 3, 3)?,
            matrix(&["cm1", "P4"], 3, 3)?,
        ))
    }

    /// The terminal gain K of (15).
    pub fn k(&self) -> &Mat<f64> {
        &self.k
    }
}

/// The design reader as a fuzz target (`interfaces::fuzz`): mutations of a valid `design.json`
/// of `s`. Invariant: an accepted design is finite and of the scenario's size.
pub fn design_target(s: Scenario, design_json: String) -> interfaces::fuzz::Target {
    interfaces::fuzz::Target::new("design JSON", vec![design_json.into_bytes()], move |b| {
        let text = String::from_utf8_lossy(b);
        match Certified::from_design_json(&s, &text, "fuzz.json") {
            Ok(d) => {
                let finite =
                    (0..d.p3.nrows()).all(|i| (0..d.p3.ncols()).all(|j| d.p3[(i, j)].is_finite()));
                if !finite {
                    return Err("accepted a design with a non-finite P3".into());
                }
                Ok(true)
            }
            Err(e) if e.to_string().contains("fuzz.json") => Ok(false),
            Err(e) => Err(format!("a refusal that does not name the file: {e}")),
        }
    })
}
