//! The `rinspipe` binary: parses arguments, runs one verb, maps its outcome to an exit code.

mod cli;

fn main() {
    std::process::exit(cli::main());
}
