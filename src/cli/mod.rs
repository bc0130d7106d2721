//! Command-line front end: argument parsing (clap derive) and the subcommands. The binary
//! only calls [`main`]; everything it does is library code.
//!
//! Exit codes: 0 success; 1 an audit or check failed; 2 usage or input errors; 130
//! interrupted (Ctrl-C: [`crate::interrupt`]).

#[macro_use]
mod context;
mod args;
mod audit;
mod diff;
mod folders;
mod montecarlo;
mod plot;
mod replay;
mod simulate;
mod smooth;
mod stress;
mod tools;
mod views;

use std::process::ExitCode;

use clap::Parser;

pub use args::{Cli, Command};

/// What a subcommand reports when it ran to completion.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    Success,
    /// An audit or check failed (exit code 1).
    CheckFailed,
}

/// Runs the parsed command line's subcommand.
pub fn run(cli: Cli) -> anyhow::Result<Outcome> {
    let q = cli.quiet;
    context::set_quiet(q);
    match cli.command {
        Command::Replay(mut a) => {
            a.filter.quiet = q;
            replay::cmd_replay(a)
        }
        Command::Compare(mut a) => {
            a.filter.quiet = q;
            replay::cmd_compare(a)
        }
        Command::Audit(a) => audit::cmd_audit(a),
        Command::Plot(a) => plot::cmd_plot(a),
        Command::Canopy(a) => plot::cmd_canopy(a),
        Command::Associate(a) => tools::cmd_associate(a),
        Command::Detect(a) => tools::cmd_detect(a),
        Command::Inspect(a) => tools::cmd_inspect(a),
        Command::Simulate(mut a) => {
            a.quiet = q;
            simulate::cmd_simulate(a)
        }
        Command::Diff(a) => diff::cmd_diff(a),
        Command::Stress(mut a) => {
            a.quiet = q;
            stress::cmd_stress(a)
        }
        Command::Merge(mut a) => {
            a.quiet = q;
            stress::cmd_merge(a)
        }
        Command::Protocol(a) => tools::cmd_protocol(a),
        Command::Frame(a) => views::cmd_frame(a),
        Command::Animate(a) => views::cmd_animate(a),
        Command::Synthetic(a) => tools::cmd_synthetic(a),
        Command::Smooth(mut a) => {
            a.quiet = q;
            smooth::cmd_smooth(a)
        }
    }
}

/// Entry point of the binary: prints the error chain and sets the exit code.
pub fn main() -> ExitCode {
    crate::interrupt::install();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return match e.kind() {
                clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion => {
                    ExitCode::SUCCESS
                }
                _ => ExitCode::from(2),
            };
        }
    };
    match run(cli) {
        Ok(Outcome::Success) => ExitCode::SUCCESS,
        Ok(Outcome::CheckFailed) => ExitCode::from(1),
        Err(e) => {
            eprintln!("error: {e}");
            // A cause whose text the message above already shows (errors that format
            // their `source` into their own message) is not repeated.
            let mut shown = e.to_string();
            for cause in e.chain().skip(1) {
                let text = cause.to_string();
                if !shown.contains(&text) {
                    eprintln!("  caused by: {text}");
                }
                shown = text;
            }
            ExitCode::from(2)
        }
    }
}
