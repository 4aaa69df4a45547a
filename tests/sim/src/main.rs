//! `stiction-sim`: the pile simulator's command line.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// The stiction pile simulator.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Measure the analytic cases by hold test and print the validation table.
    Validate,
}

fn main() -> ExitCode {
    match Args::parse().command {
        Cmd::Validate => {
            let checks = stiction_sim::validate::run();
            println!(
                "{:<68} {:>10} {:>10} {:>8}",
                "case", "expected N", "measured N", "error"
            );
            let mut ok = true;
            for c in &checks {
                let measured = c
                    .measured_n
                    .map_or("capped".to_owned(), |m| format!("{m:.3}"));
                println!(
                    "{:<68} {:>10.3} {:>10} {:>7.3}%",
                    c.name,
                    c.expected_n,
                    measured,
                    c.error() * 100.0
                );
                ok &= c.error() <= stiction_sim::validate::TOLERANCE;
            }
            if ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
