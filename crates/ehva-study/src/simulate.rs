//! The work of `ehva simulate`: the simulated twin of a dataset (input columns plus the
//! simulated channels), the per-run metrics of `metrics.json`, and the output folder.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{json, Value};

use ehva_data::{Column, Dataset, Table};
use ehva_model::runmodel::{self, Model, Prediction};
use ehva_sim::metrics::LiftMetrics;
use ehva_sim::ServovalveModel;

use crate::{outdir, Error, Result};

/// Columns of a run that drive the model (copied to a simulated dataset), unless the test
/// predicts them (the ER valve's tests drive with `q_m3s`, `e_kVmm` or `pd_Pa`).
const INPUT_COLUMNS: &[&str] = &[
    "sample", "t_s", "u_V", "i_A", "dp_Pa", "pcyl_Pa", "pS_Pa", "f_Hz", "q_m3s", "e_kVmm", "pd_Pa",
];

/// The simulated twin of a dataset: the runs' input columns plus the simulated channels.
pub fn simulated_dataset(ds: &Dataset, preds: &[Prediction], source: &str) -> Dataset {
    let mut out = ds.clone();
    out.meta.synthetic = true;
    out.meta.source = Some(source.to_string());
    out.meta.title = Some(format!(
        "Simulated: {}",
        ds.meta.title.as_deref().unwrap_or(&ds.meta.name)
    ));
    for (run, pred) in out.runs.iter_mut().zip(preds) {
        let input_col = run.input().map(|(k, _)| k.column());
        let mut table = Table::new();
        let predicted = runmodel::model_channels(run.test);
        for c in INPUT_COLUMNS.iter().filter(|c| !predicted.contains(c)) {
            if let Some(v) = run.table.get(c) {
                table.columns.push(Column::new(*c, v.to_vec()));
            }
        }
        for c in runmodel::model_channels(run.test) {
            if Some(*c) == input_col {
                continue;
            }
            if let Some(v) = pred.channel(c) {
                table.columns.push(Column::new(*c, v.to_vec()));
            }
        }
        run.table = table;
    }
    out
}

/// Dotted metric names (`step.q_m3s.max`) as nested JSON objects.
fn nested_metrics(metrics: &BTreeMap<String, f64>) -> Value {
    let mut root = serde_json::Map::new();
    for (key, v) in metrics {
        let mut parts: Vec<&str> = key.split('.').collect();
        let last = parts.pop().unwrap_or_default();
        let mut node = Some(&mut root);
        for part in parts {
            node = node.and_then(|n| {
                n.entry(part.to_string())
                    .or_insert_with(|| json!({}))
                    .as_object_mut()
            });
        }
        if let Some(n) = node {
            n.insert(last.to_string(), json!(v));
        }
    }
    Value::Object(root)
}

/// Per-run metrics for `metrics.json`.
pub fn run_metrics(ds: &Dataset, preds: &[Prediction], rpm_default: Option<f64>) -> Result<Value> {
    let mut runs = serde_json::Map::new();
    for (run, pred) in ds.runs.iter().zip(preds) {
        let Prediction::Lift(out) = pred else {
            if let Prediction::Traces(t) = pred {
                if !t.metrics.is_empty() {
                    runs.insert(run.id.clone(), nested_metrics(&t.metrics));
                }
            }
            continue;
        };
        let (_, input) = run
            .input()
            .ok_or_else(|| Error::Unfinished("lift run without input".into()))?;
        let rpm = run.condition("engine_speed_rpm").or(rpm_default);
        let m = LiftMetrics::from_output(out, input, rpm)?;
        let events: Vec<Value> = out
            .events
            .iter()
            .map(|e| json!({"t_s": e.t_s, "kind": format!("{:?}", e.kind), "velocity_m_s": e.velocity_m_s}))
            .collect();
        runs.insert(
            run.id.clone(),
            json!({
                "opening_delay_s": m.opening_delay_s,
                "opening_time_s": m.opening_time_s,
                "closing_time_s": m.closing_time_s,
                "seating_velocity_m_s": m.seating_velocity_m_s,
                "max_lift_m": m.max_lift_m,
                "angle_cross_section_deg_mm": m.angle_cross_section_deg_mm,
                "engine_speed_rpm": rpm,
                "events": events,
                "solver": {"steps": out.stats.steps, "rejected": out.stats.rejected,
                           "rhs_evals": out.stats.rhs_evals, "jacobians": out.stats.jacobians},
            }),
        );
    }
    Ok(Value::Object(runs))
}

/// A dataset simulated: the twin to write and `metrics.json` (`runs.<id>` per run).
pub struct Simulation {
    pub dataset: Dataset,
    pub metrics: Value,
}

/// The simulated twin and metrics of `ds` from the model's predictions.
pub fn simulation(
    ds: &Dataset,
    model: &Model,
    preds: &[Prediction],
    rpm_default: Option<f64>,
) -> Result<Simulation> {
    let source = format!(
        "ehva simulate of dataset `{}` ({} runs){}",
        ds.meta.name,
        ds.runs.len(),
        if model.servovalve == ServovalveModel::TwoStage {
            ", two-stage servovalve"
        } else {
            ""
        }
    );
    let dataset = simulated_dataset(ds, preds, &source);
    let metrics = json!({
        "dataset": ds.meta.name,
        "effects": model.effects.iter().map(|e| e.name()).collect::<Vec<_>>(),
        "runs": run_metrics(ds, preds, rpm_default)?,
    });
    Ok(Simulation { dataset, metrics })
}

impl Simulation {
    /// Writes the twin and `metrics.json` into `out`, whole or not at all.
    pub fn write(&self, out: &Path) -> Result<()> {
        outdir::write_atomically(out, |dir| {
            ehva_data::write(&self.dataset, dir)?;
            std::fs::write(
                dir.join("metrics.json"),
                serde_json::to_string_pretty(&self.metrics)? + "\n",
            )?;
            Ok(())
        })
    }
}
