//! The `ehva` binary: all logic lives in `ehva-cli`.
fn main() {
    std::process::exit(ehva_cli::main_with_args(std::env::args_os()));
}
