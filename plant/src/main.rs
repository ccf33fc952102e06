//! `jservo-plant`: the robot side of jservo as its own process.

use std::io::{self, ErrorKind};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use jservo_plant::{kinematics_cli, ModelKind};

/// The robot side of jservo: kinematic models and (later) the simulated youBot process.
#[derive(Debug, Parser)]
#[command(name = "jservo-plant", version, about)]
#[command(after_help = "Exit codes: 0 ok, 1 some input failed or an I/O error, 2 usage error.")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Forward kinematics and Jacobian for joint vectors read as JSON lines on stdin.
    ///
    /// Each input line is `{"q": [x, y, phi, q1, q2, q3, q4, q5]}` (metres, radians; arm zero =
    /// candle). Each answer line is `{"tip": [x, y, z], "jacobian": [[8], [8], [8]]}` with rows
    /// x, y, z. An invalid line is answered `{"error": "...", "line": N}` and the rest is still
    /// processed; blank lines are skipped. Exit code 1 if any line failed.
    Kinematics {
        /// Kinematic model: `youbot-paper` (home tip [0.143, 0, 0.648]) or `youbot` (URDF chain).
        #[arg(long, default_value = "youbot-paper")]
        model: ModelKind,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Kinematics { model } => {
            let stdin = io::stdin().lock();
            let stdout = io::BufWriter::new(io::stdout().lock());
            match kinematics_cli::run(&model.build(), stdin, stdout) {
                Ok(summary) if summary.failed == 0 => ExitCode::SUCCESS,
                Ok(summary) => {
                    eprintln!(
                        "jservo-plant: {} of {} lines failed",
                        summary.failed,
                        summary.failed + summary.ok
                    );
                    ExitCode::from(1)
                }
                Err(e) if e.kind() == ErrorKind::BrokenPipe => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("jservo-plant: {e}");
                    ExitCode::from(1)
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_kinematics_models() {
        let cli = Cli::try_parse_from(["jservo-plant", "kinematics", "--model", "youbot"]).unwrap();
        assert!(matches!(
            cli.command,
            Command::Kinematics {
                model: ModelKind::Youbot
            }
        ));
        let cli = Cli::try_parse_from(["jservo-plant", "kinematics"]).unwrap();
        assert!(matches!(
            cli.command,
            Command::Kinematics {
                model: ModelKind::YoubotPaper
            }
        ));
        assert!(Cli::try_parse_from(["jservo-plant", "kinematics", "--model", "ur5"]).is_err());
        assert!(Cli::try_parse_from(["jservo-plant"]).is_err());
    }
}
