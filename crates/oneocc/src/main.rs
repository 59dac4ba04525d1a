//! `oneocc`: the OneOcc command-line tool. Every subcommand reports a bad input as one line
//! naming the file and the problem, exits non-zero, and leaves no partial output file.

mod bench_cmd;
mod demo;
mod demo_quadocc;
mod eval_cmd;
mod gt_cmd;
mod io;
mod limits;
mod mcap_cmd;
mod memory;
mod ocam_cmd;
mod picture;
mod poses;
mod predict_cmd;
mod progress;
mod sim_cmd;
mod tables_cmd;
mod unwarp_cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Semantic occupancy from a single panoramic camera (OneOcc), in Rust.
#[derive(Parser)]
#[command(name = "oneocc", version, about)]
struct Cli {
    /// The most memory a network's buffers may take (bytes, or with K, M, G, T: `2G`); a model
    /// needing more is refused before anything is allocated. Default: the machine's memory.
    #[arg(long, global = true, value_name = "SIZE", value_parser = oneocc::infer::parse_bytes)]
    max_memory: Option<u64>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// OCam/Taylor camera model tools (points on stdin, results on stdout).
    Ocam {
        #[command(subcommand)]
        command: ocam_cmd::OcamCommand,
    },
    /// Unwarp a camera image (e.g. a PAL annulus) to an equirectangular panorama.
    Unwarp(unwarp_cmd::UnwarpArgs),
    /// Score predicted volumes against ground truth (P, R, IoU, per-class IoU, MonoScene mIoU,
    /// present-classes mIoU).
    Eval(eval_cmd::EvalArgs),
    /// The main job: simulate an unseen scene, build its ground truth, run the shipped model
    /// on it and print the metrics and timings (`--preset quadocc`: the PAL robot).
    Demo(demo::DemoArgs),
    /// Simulate a synthetic H3O or QuadOcc dataset (seeded, deterministic).
    Sim(sim_cmd::SimArgs),
    /// Build ground-truth occupancy volumes from a dataset.
    Gt {
        #[command(subcommand)]
        command: gt_cmd::GtCommand,
    },
    /// Write the network's projection tables (sample positions, FoV masks, J) for a camera set-up.
    Tables(tables_cmd::TablesArgs),
    /// Predict semantic occupancy with the network from an ER panorama and/or a PAL's raw
    /// annulus and its calibration (the ER strip is then computed).
    Predict(predict_cmd::PredictArgs),
    /// Time the network per stage on each backend beside PyTorch and onnxruntime.
    Bench(bench_cmd::BenchArgs),
}

/// A closed stdout or stderr pipe (`oneocc eval ... | head -1`) ends the process quietly by
/// SIGPIPE, as other Unix tools do (the shell reports 128 + 13 = 141), instead of a panic in
/// `println!` (Rust ignores SIGPIPE by default and turns the write into an error).
#[cfg(unix)]
fn default_sigpipe() {
    // SAFETY: called once at the start of `main`, before any thread exists; SIG_DFL is a valid
    // disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() -> ExitCode {
    #[cfg(unix)]
    default_sigpipe();
    let cli = Cli::parse();
    if let Some(bytes) = cli.max_memory {
        oneocc::infer::set_max_memory(bytes);
    }
    let result = match cli.command {
        Command::Ocam { command } => ocam_cmd::run(command),
        Command::Unwarp(args) => unwarp_cmd::run(&args),
        Command::Eval(args) => eval_cmd::run(&args),
        Command::Demo(args) => demo::run(&args),
        Command::Sim(args) => sim_cmd::run(&args),
        Command::Gt { command } => gt_cmd::run(command),
        Command::Tables(args) => tables_cmd::run(&args),
        Command::Predict(args) => predict_cmd::run(&args),
        Command::Bench(args) => bench_cmd::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
