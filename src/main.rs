//! The `motiondb` command line: `serve` runs the HTTP service; `eval` and
//! `bench` measure retrieval quality and speed on a folder of clips.

use clap::{Parser, Subcommand};

use motiondb::config::ServeArgs;
use motiondb::service::{Application, shutdown_signal};

#[derive(Parser)]
#[command(name = "motiondb", version, about = "A motion-capture database that finds BVH clips by what they look like")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the HTTP service.
    Serve(ServeArgs),
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "motiondb=info,tower_http=info".into());
    tracing_subscriber::fmt().with_env_filter(filter).init();
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Serve(args) => {
            init_tracing();
            let config = match args.check() {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("motiondb: {e}");
                    return std::process::ExitCode::from(2);
                }
            };
            let rt = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
                Ok(rt) => rt,
                Err(e) => {
                    eprintln!("motiondb: cannot start the runtime: {e}");
                    return std::process::ExitCode::FAILURE;
                }
            };
            rt.block_on(async move {
                let app = match Application::build(config).await {
                    Ok(a) => a,
                    Err(e) => {
                        eprintln!("motiondb: {e}");
                        return std::process::ExitCode::FAILURE;
                    }
                };
                tracing::info!(addr = %app.local_addr(), "motiondb listening");
                match app.run_until(shutdown_signal()).await {
                    Ok(()) => std::process::ExitCode::SUCCESS,
                    Err(e) => {
                        eprintln!("motiondb: {e}");
                        std::process::ExitCode::FAILURE
                    }
                }
            })
        }
    }
}
