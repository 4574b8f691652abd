use anyhow::Context;
use clap::Subcommand;
use dqdmp_dq::vectors::{self, TOL_ILL, TOL_WELL};
use std::{path::PathBuf, process::ExitCode};

#[derive(Debug, Subcommand)]
pub enum DqCmd {
    /// Compare the UDQ math with a test-vector file of the `dq_vectors.json` schema.
    CheckVectors {
        /// The vector file.
        file: PathBuf,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: DqCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        DqCmd::CheckVectors { file, json } => {
            let text = std::fs::read_to_string(&file)
                .with_context(|| format!("reading {}", file.display()))?;
            let report = vectors::check_str(&text)
                .with_context(|| format!("checking {}", file.display()))?;
            if json {
                let quantities: serde_json::Map<String, serde_json::Value> = report
                    .quantities
                    .iter()
                    .map(|(k, q)| {
                        (
                            k.clone(),
                            serde_json::json!({
                                "max_err_well": q.max_err_well,
                                "max_err_ill": q.max_err_ill,
                                "n": q.n,
                                "failures": q.failures,
                            }),
                        )
                    })
                    .collect();
                let out = serde_json::json!({
                    "cases": report.cases,
                    "skipped": report.skipped,
                    "quantities": quantities,
                    "tolerance_well": TOL_WELL,
                    "tolerance_ill": TOL_ILL,
                    "pass": report.pass,
                });
                println!("{}", serde_json::to_string_pretty(&out)?);
            } else {
                println!(
                    "{} cases ({} skipped as ambiguous); tolerances {TOL_WELL:e} well-conditioned, {TOL_ILL:e} ill-conditioned",
                    report.cases, report.skipped
                );
                println!(
                    "{:<14} {:>6} {:>12} {:>12} {:>8}",
                    "quantity", "n", "max_err_well", "max_err_ill", "failures"
                );
                for (k, q) in &report.quantities {
                    println!(
                        "{k:<14} {:>6} {:>12.3e} {:>12.3e} {:>8}",
                        q.n, q.max_err_well, q.max_err_ill, q.failures
                    );
                }
                for f in &report.failures {
                    println!("FAIL {f}");
                }
                println!("{}", if report.pass { "PASS" } else { "FAIL" });
            }
            Ok(if report.pass {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
    }
}
