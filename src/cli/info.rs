//! `mosaicnav info`: the adapter and the device limits in use.

use anyhow::Result;

use mosaicnav::gpu::GpuContext;

#[derive(clap::Args)]
pub struct InfoArgs {
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(a: InfoArgs) -> Result<()> {
    let ctx = GpuContext::new()?;
    let r = ctx.report();
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!("adapter: {}", r.name);
        println!("backend: {}", r.backend);
        println!("device type: {}", r.device_type);
        println!("driver: {} ({})", r.driver, r.driver_info);
        println!("limits in use:");
        let l = serde_json::to_value(&r.limits)?;
        if let Some(map) = l.as_object() {
            for (k, v) in map {
                println!("  {k}: {v}");
            }
        }
    }
    Ok(())
}
