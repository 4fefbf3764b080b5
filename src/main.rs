//! The `smfcouple` command line: parses arguments and runs a subcommand.

use clap::{CommandFactory, Parser, Subcommand};

/// Couple starlight into a single-mode fiber behind adaptive optics.
#[derive(Parser, Debug)]
#[command(name = "smfcouple", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        None => {
            Cli::command().print_help()?;
            Ok(())
        }
    }
}
