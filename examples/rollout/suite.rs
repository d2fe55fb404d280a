//! `--suite DIR`: every scenario file of a folder, each of its specs a case, run under every
//! row and printed as one table, per case and overall, with the MILP expert's answer as the
//! reference of which starts are satisfiable.

use std::path::{Path, PathBuf};

use crate::run::Record;
use crate::{
    Args, Settings, load_scenario, load_specs, progress, report, rows, run_rows, write_json,
};

/// The suite's scenario files, in name order.
fn scenario_files(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let entries = std::fs::read_dir(dir).map_err(|e| format!("--suite {}: {e}", dir.display()))?;
    let mut files = vec![];
    for entry in entries {
        let path = entry
            .map_err(|e| format!("--suite {}: {e}", dir.display()))?
            .path();
        if path.extension().is_some_and(|e| e == "toml") && path.is_file() {
            files.push(path);
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(format!(
            "--suite {}: holds no scenario file (*.toml)",
            dir.display()
        ));
    }
    Ok(files)
}

/// Runs the suite of `dir` and prints its table.
pub fn run(args: &Args, dir: &Path, settings: Settings) -> Result<(), String> {
    let rows = rows(args.shield, args.backend, true)?;
    // Every file is read and checked before any rollout runs.
    let mut cases = vec![];
    for path in scenario_files(dir)? {
        let (scenario, robot) = load_scenario(&path).map_err(|e| format!("--suite {e}"))?;
        let specs =
            load_specs(&scenario, None).map_err(|e| format!("--suite {}: {e}", path.display()))?;
        let name = path
            .file_stem()
            .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
        cases.push((name, scenario, robot, specs));
    }
    let total: usize = cases.iter().map(|c| c.3.names.len()).sum::<usize>() * rows.len() * args.n;
    let bar = progress(total as u64)?;
    let mut records: Vec<Record> = vec![];
    for (name, scenario, robot, specs) in &cases {
        let mut batch = run_rows(args, settings, (scenario, robot), specs, &rows, &bar)?;
        for record in &mut batch {
            record.case = Some(name.clone());
        }
        records.extend(batch);
    }
    bar.finish_and_clear();
    let names: Vec<(String, Vec<String>)> = cases
        .iter()
        .map(|(name, _, _, specs)| (name.clone(), specs.names.clone()))
        .collect();
    report::suite(&rows, &names, &records, (args.n, args.seed), settings);
    if let Some(path) = &args.json {
        write_json(path, &records)?;
    }
    Ok(())
}
