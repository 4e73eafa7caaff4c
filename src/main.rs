//! `mosaicnav`: the command-line front end. Arguments are parsed and results printed by
//! [`cli`] (one file per command); every piece of work is a library call a test can reach.

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    args.init_logging();
    let result = cli::run(args);
    // MOSAICNAV_PROFILE=1: the device time per label, for whichever command ran, and the
    // process's peak memory (VmHWM: this process's own, unlike a parent's rusage of it,
    // which on Linux also counts the parent's pages from before the exec).
    mosaicnav::gpu::profile::report();
    if mosaicnav::gpu::profile::enabled()
        && let Some(b) = mosaicnav::mosaic::build::peak_memory_bytes()
    {
        eprintln!(
            "profile peak memory (VmHWM): {:.1} MiB",
            b as f64 / 1048576.0
        );
    }
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mosaicnav: error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}
