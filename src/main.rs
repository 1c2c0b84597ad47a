//! The `ehva` binary: the command line is `ehva-cli` (which parses, calls and prints); the work
//! is in the library crates.
fn main() {
    std::process::exit(ehva_cli::main_with_args(std::env::args_os()));
}
