use std::process::ExitCode;

fn main() -> ExitCode {
    vpslam::cli::main()
}
