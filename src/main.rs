//! The `rinspipe` binary: parses arguments, runs one verb, maps its outcome to an exit code.

mod cli;

fn main() {
    rinspipe::dataset::atomic::remove_temporaries_on_interrupt();
    std::process::exit(cli::main());
}
