//! `gcs`: the terminal ground station, and subcommands for scripts (`gcs --help`).

fn main() -> std::process::ExitCode {
    gcs::cli::main()
}
