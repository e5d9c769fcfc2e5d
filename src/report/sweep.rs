//! A gain sweep's own files: `sweep.csv` (one row per grid point: the gains, each
//! controller's mean accumulated error, the SMC's win rate and every spec's failure
//! probability) and the `report.html` table that links each point's full report.

use super::page::esc;
use super::ReportError;
use crate::study::Study;
use serde_json::Value;
use std::path::Path;

/// The failure specs' names, from the first sweep point.
fn spec_names(table: &[Value]) -> Vec<String> {
    table
        .first()
        .and_then(|r| r["pi_failures"].as_array())
        .map_or(Vec::new(), |a| {
            a.iter()
                .map(|f| f["spec"].as_str().unwrap_or("?").to_string())
                .collect()
        })
}

pub fn write_sweep_csv(path: &Path, fields: &[String], table: &[Value]) -> Result<(), ReportError> {
    let csv_err = |e: csv::Error| ReportError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e),
    };
    let mut w = csv::Writer::from_path(path).map_err(csv_err)?;
    let mut header: Vec<String> = vec!["point".into()];
    header.extend(fields.iter().cloned());
    header.extend(
        [
            "pi_mean_abs_error_sum_mm",
            "smc_mean_abs_error_sum_mm",
            "smc_win_rate",
        ]
        .map(String::from),
    );
    let specs = spec_names(table);
    for sp in &specs {
        header.push(format!("pi_p_{sp}"));
        header.push(format!("smc_p_{sp}"));
    }
    w.write_record(&header).map_err(csv_err)?;
    for r in table {
        let mut rec = vec![r["point"].to_string()];
        rec.extend(
            fields
                .iter()
                .map(|f| format!("{:?}", r["values"][f].as_f64().unwrap_or(f64::NAN))),
        );
        for k in ["pi_mean_abs_error_sum_mm", "smc_mean_abs_error_sum_mm"] {
            rec.push(format!("{:?}", r[k]["mean"].as_f64().unwrap_or(f64::NAN)));
        }
        rec.push(format!(
            "{:?}",
            r["smc_win_rate"]["rate"].as_f64().unwrap_or(f64::NAN)
        ));
        for k in 0..specs.len() {
            rec.push(format!(
                "{:?}",
                r["pi_failures"][k]["probability"].as_f64().unwrap_or(f64::NAN)
            ));
            rec.push(format!(
                "{:?}",
                r["smc_failures"][k]["probability"].as_f64().unwrap_or(f64::NAN)
            ));
        }
        w.write_record(&rec).map_err(csv_err)?;
    }
    w.flush().map_err(|e| ReportError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    Ok(())
}

pub fn sweep_page(study: &Study, fields: &[String], table: &[Value]) -> String {
    let ci = |v: &Value| {
        format!(
            "{:.3} [{:.3}, {:.3}]",
            v["mean"].as_f64().unwrap_or(f64::NAN),
            v["mean_ci95"][0].as_f64().unwrap_or(f64::NAN),
            v["mean_ci95"][1].as_f64().unwrap_or(f64::NAN)
        )
    };
    let mut h = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>{0} — gain sweep</title>\
         <style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:4px 8px;text-align:right}}</style>\
         </head><body><h1>{0}: gain sweep</h1><p>{1}</p><p>Each point runs the same sampled platforms (same sampler and seed) \
         under both controllers; its full report is linked. Mean accumulated absolute error in mm with its 95 % Student-t interval; \
         failure probabilities are fractions of instances (Clopper–Pearson intervals in each point's report).</p><table><tr><th>point</th>",
        esc(&study.name),
        esc(&study.description)
    );
    for f in fields {
        h += &format!("<th>{}</th>", esc(f));
    }
    h += "<th>PI error (mm)</th><th>SMC error (mm)</th><th>SMC win rate</th>";
    let specs = spec_names(table);
    for s in &specs {
        h += &format!("<th>P({0}) PI</th><th>P({0}) SMC</th>", esc(s));
    }
    h += "</tr>";
    for r in table {
        h += &format!(
            "<tr><td><a href=\"{}\">{}</a></td>",
            r["report"].as_str().unwrap_or(""),
            r["point"]
        );
        for f in fields {
            h += &format!("<td>{}</td>", r["values"][f]);
        }
        h += &format!(
            "<td>{}</td><td>{}</td><td>{:.3}</td>",
            ci(&r["pi_mean_abs_error_sum_mm"]),
            ci(&r["smc_mean_abs_error_sum_mm"]),
            r["smc_win_rate"]["rate"].as_f64().unwrap_or(f64::NAN)
        );
        for k in 0..specs.len() {
            h += &format!(
                "<td>{:.3}</td><td>{:.3}</td>",
                r["pi_failures"][k]["probability"].as_f64().unwrap_or(f64::NAN),
                r["smc_failures"][k]["probability"].as_f64().unwrap_or(f64::NAN)
            );
        }
        h += "</tr>";
    }
    h + "</table></body></html>"
}
