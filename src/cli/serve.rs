//! `mosaicnav serve`: the operator's station on a map ([`mosaicnav::serve`]): checks the map,
//! world and output folder, listens, prints the address, and serves until interrupted.

use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;

use anyhow::{Result, bail};

use mosaicnav::serve::{DEFAULT_BIND, Server, Station, StationConfig};

use super::WorldArgs;

#[derive(clap::Args)]
pub struct ServeArgs {
    /// Map directory (map.json with mosaic.png and mask.png, or a tiled map's mosaic.tif);
    /// must be metric.
    #[arg(long)]
    map: PathBuf,
    /// TCP port (0: any free port, printed at start).
    #[arg(long, default_value_t = 8080)]
    port: u16,
    /// Address to listen on [default: 127.0.0.1, this machine only]. Any other (e.g.
    /// 0.0.0.0) lets other machines drive the vehicle: there is no authentication.
    #[arg(long)]
    bind: Option<IpAddr>,
    /// Fly the simulator's vehicle over the world the map was made from (the only vehicle
    /// today: a live vehicle interface is not built).
    #[arg(long)]
    sim: bool,
    /// The world the map was made from.
    #[command(flatten)]
    world: WorldArgs,
    /// Folder the missions are written into, each as a new mission-NNN folder (created if
    /// missing; nothing in it is ever replaced).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: ServeArgs) -> Result<()> {
    if !a.sim {
        bail!(
            "give --sim: the simulated vehicle is the only one the station flies today (a live vehicle interface is not built)"
        );
    }
    let world = a
        .world
        .source("give --seed N or --world IMAGE (the world the map was made from)")?;
    let station = Station::open(StationConfig {
        map_dir: a.map.clone(),
        world,
        out_dir: a.out.clone(),
    })?;
    let addr = SocketAddr::new(a.bind.unwrap_or(DEFAULT_BIND), a.port);
    let server = Server::start(station, addr)?;
    println!(
        "mosaicnav serve: the operator's station on http://{}/ (map {}, missions into {}); Ctrl-C ends it",
        server.addr(),
        a.map.display(),
        a.out.display()
    );
    server.wait();
    Ok(())
}
