//! The `talo` binary: parse, call the library, print, map errors to exit codes (DESIGN.md §2).

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
