//! Command-line front end. TODO(me)
use std::process::ExitCode;

pub fn main() -> ExitCode {
    ExitCode::SUCCESS
}
