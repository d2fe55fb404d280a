//! Offline robustness of an STL spec on a CSV signal.
//!
//! ```text
//! cargo run --release --example robustness -- --spec FILE --signal FILE.csv [--online]
//! ```
//!
//! Prints `t,robustness` and one row per t where ρ(φ, t) is defined. With `--online` the same
//! rows come from pushing the samples one by one through the allocation-free monitor. On any
//! error it prints the error (with the byte offset for spec errors) to stderr and exits with
//! status 2.

use std::path::PathBuf;
use std::process::ExitCode;

use pastel::Error;
use pastel::signal::Signal;

const USAGE: &str = "usage: robustness --spec FILE --signal FILE.csv [--online]";

struct Args {
    spec: PathBuf,
    signal: PathBuf,
    online: bool,
}

fn parse_args() -> Result<Args, String> {
    let (mut spec, mut signal, mut online) = (None, None, false);
    let mut args = std::env::args_os().skip(1);
    while let Some(flag) = args.next() {
        let slot = match flag.to_str() {
            Some("--spec") => &mut spec,
            Some("--signal") => &mut signal,
            Some("--online") => {
                online = true;
                continue;
            }
            Some("-h" | "--help") => return Err(USAGE.to_owned()),
            _ => return Err(format!("unknown argument {flag:?}\n{USAGE}")),
        };
        let value = args
            .next()
            .ok_or_else(|| format!("{flag:?} needs a value\n{USAGE}"))?;
        *slot = Some(PathBuf::from(value));
    }
    match (spec, signal) {
        (Some(spec), Some(signal)) => Ok(Args {
            spec,
            signal,
            online,
        }),
        _ => Err(USAGE.to_owned()),
    }
}

fn run(args: &Args) -> Result<String, Error> {
    let spec = std::fs::read_to_string(&args.spec).map_err(|source| Error::Io {
        path: args.spec.clone(),
        source,
    })?;
    let signal = Signal::from_csv_path(&args.signal)?;
    let rho = if args.online {
        pastel::online_robustness(&spec, &signal)?
    } else {
        pastel::offline_robustness(&spec, &signal)?
    };
    let mut out = String::from("t,robustness\n");
    for (t, r) in rho.iter().enumerate() {
        out.push_str(&format!("{t},{r}\n"));
    }
    Ok(out)
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(args) => args,
        Err(message) => {
            eprintln!("{message}");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(table) => {
            print!("{table}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
