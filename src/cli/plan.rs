//! `mosaicnav plan`: a path from a cost grid, a valid mask or a map folder, with its
//! waypoints, the reduced cost grid and the Fig. 3-like picture on request. Every output is
//! checked before any work, and none may be one of the inputs.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::ArgGroup;
use serde_json::json;

use mosaicnav::mosaic::map::{MASK_PNG, MOSAIC_PNG, MOSAIC_TIF, Map, MapFile, MapRaster};
use mosaicnav::output::{FileKind, check_file_replaceable};
use mosaicnav::plan::cost::{CostConfig, build_cost_map};
use mosaicnav::plan::planner::{Plan, plan_on_cost, plan_on_map};
use mosaicnav::plan::waypoints::WaypointConfig;
use mosaicnav::plan::{Grid, npy};
use mosaicnav::raster::ImageView;
use mosaicnav::raster::{self, PlanarRgb};
use mosaicnav::report::{PlanFigure, plan_figure, save_png};

use super::point;

#[derive(clap::Args)]
#[command(group(ArgGroup::new("input").required(true).args(["cost", "mask", "map"])))]
pub struct PlanArgs {
    /// Cost grid (.npy, 2-D float; +inf = forbidden): --from/--to are its cells.
    #[arg(long)]
    cost: Option<PathBuf>,
    /// Valid-region mask (non-zero = mosaic data): --from/--to are its pixels.
    #[arg(long)]
    mask: Option<PathBuf>,
    /// Map folder (`mosaicnav build`'s): plans on its mask.png, at the size its map.json
    /// declares, and draws --plot over its mosaic.png.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Mask of regions to avoid (non-zero = avoid), same size as the valid mask.
    #[arg(long, conflicts_with = "cost")]
    avoid: Option<PathBuf>,
    /// Start, "X,Y".
    #[arg(long, allow_hyphen_values = true, value_parser = point("--from"))]
    from: [f64; 2],
    /// Goal, "X,Y".
    #[arg(long, allow_hyphen_values = true, value_parser = point("--to"))]
    to: [f64; 2],
    /// Mosaic pixels per planning cell (integer ≥ 1) [default: 4].
    #[arg(long, allow_hyphen_values = true, conflicts_with = "cost")]
    scale: Option<usize>,
    /// Write the reduced cost grid (float64 .npy, +inf = forbidden) for later --cost runs.
    #[arg(long, conflicts_with = "cost")]
    save_cost: Option<PathBuf>,
    /// Write a picture of the path over the mosaic (or mask) beside the cost image.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Where `plan` gets its grid.
enum Source {
    Cost(PathBuf),
    Mask(PathBuf),
    Map(PathBuf),
}

struct PlanRequest {
    source: Source,
    avoid: Option<PathBuf>,
    from: (f64, f64),
    to: (f64, f64),
    scale: Option<usize>,
    save_cost: Option<PathBuf>,
    plot: Option<PathBuf>,
}

pub fn run(a: PlanArgs) -> Result<()> {
    let source = match (a.cost, a.mask, a.map) {
        (Some(c), _, _) => Source::Cost(c),
        (_, Some(m), _) => Source::Mask(m),
        (_, _, Some(d)) => Source::Map(d),
        // clap's required group guarantees one of the three.
        (None, None, None) => bail!("one of --cost, --mask or --map is required"),
    };
    let request = PlanRequest {
        source,
        avoid: a.avoid,
        from: (a.from[0], a.from[1]),
        to: (a.to[0], a.to[1]),
        scale: a.scale,
        save_cost: a.save_cost,
        plot: a.plot,
    };
    plan(&request, a.json)
}

fn load_mask(
    path: &Path,
    what: &str,
    limits: &raster::ImageLimits,
) -> Result<(Vec<u8>, usize, usize)> {
    let img =
        raster::load_grey_within(path, limits).with_context(|| format!("reading the {what}"))?;
    Ok((img.to_mask(), img.width, img.height))
}

/// Plans over a valid mask file; the picture for `--plot` is the mosaic when there is one.
fn plan_mask(
    mask_path: &Path,
    mosaic_path: Option<PathBuf>,
    req: &PlanRequest,
    waypoint_cfg: &WaypointConfig,
    limits: &raster::ImageLimits,
) -> Result<(Plan, Grid<f64>, usize, Option<PlanarRgb>)> {
    let (mask, w, h) = load_mask(mask_path, "valid mask", limits)?;
    let (p, cost, scale) = plan_valid(
        &mask,
        w,
        h,
        &mask_path.display().to_string(),
        req,
        waypoint_cfg,
    )?;
    let background = if req.plot.is_some() {
        let pic = mosaic_path
            .filter(|m| m.is_file())
            .unwrap_or_else(|| mask_path.to_path_buf());
        Some(raster::load_rgb_within(&pic, limits)?)
    } else {
        None
    };
    Ok((p, cost, scale, background))
}

/// Plans over a valid mask (1: valid) of `w` × `h` pixels, named `what` in errors: the plan,
/// the cost grid and its scale.
fn plan_valid(
    mask: &[u8],
    w: usize,
    h: usize,
    what: &str,
    req: &PlanRequest,
    waypoint_cfg: &WaypointConfig,
) -> Result<(Plan, Grid<f64>, usize)> {
    let avoid = match &req.avoid {
        Some(p) => {
            let (a, aw, ah) = load_mask(p, "avoid mask", &raster::ImageLimits::MASK)?;
            if (aw, ah) != (w, h) {
                bail!(
                    "the avoid mask {} is {aw}×{ah} but the valid mask {what} is {w}×{h}",
                    p.display(),
                );
            }
            Some(a)
        }
        None => None,
    };
    let config = CostConfig {
        scale: req.scale.unwrap_or(CostConfig::default().scale),
        ..CostConfig::default()
    };
    let map = build_cost_map(
        ImageView::new(w, h, mask),
        avoid.as_deref().map(|a| ImageView::new(w, h, a)),
        &config,
    )
    .with_context(|| format!("cost map of {what}"))?;
    let p = plan_on_map(&map, req.from, req.to, waypoint_cfg)?;
    Ok((p, map.cost, map.scale))
}

fn plan(req: &PlanRequest, json: bool) -> Result<()> {
    let waypoint_cfg = WaypointConfig::default();
    // Outputs are checked before any work; none may be one of the inputs.
    let mut inputs: Vec<PathBuf> = req.avoid.iter().cloned().collect();
    match &req.source {
        Source::Cost(p) | Source::Mask(p) => inputs.push(p.clone()),
        Source::Map(d) => inputs.extend([d.join(MASK_PNG), d.join(MOSAIC_PNG), d.join(MOSAIC_TIF)]),
    }
    let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    if let Some(p) = &req.save_cost {
        check_file_replaceable(p, FileKind::Npy, &inputs)?;
    }
    if let Some(p) = &req.plot {
        check_file_replaceable(p, FileKind::Png, &inputs)?;
    }
    if req.save_cost.is_some() && req.save_cost == req.plot {
        bail!("--save-cost and --plot name the same file");
    }
    // (plan, cost grid, scale, picture for --plot)
    let (result, cost, scale, background): (Plan, Grid<f64>, usize, Option<PlanarRgb>) = match &req
        .source
    {
        Source::Cost(path) => {
            let cost = npy::read_npy(path)
                .with_context(|| format!("reading the cost grid {}", path.display()))?
                .into_f64();
            let p = plan_on_cost(&cost, req.from, req.to, &waypoint_cfg)?;
            (p, cost, 1, None)
        }
        Source::Mask(path) => {
            plan_mask(path, None, req, &waypoint_cfg, &raster::ImageLimits::MASK)?
        }
        Source::Map(dir) if MapFile::read(dir)?.raster == MapRaster::Tiff => {
            // A tiled map: its mask is read from mosaic.tif's alpha, band by band; the
            // --plot figure shows the valid region (the whole mosaic is not loaded).
            let map = Map::load_tiled(dir)?;
            let what = dir.join(MOSAIC_TIF).display().to_string();
            let (w, h) = (map.width(), map.height());
            let (p, cost, scale) = plan_valid(&map.valid_mask()?, w, h, &what, req, &waypoint_cfg)?;
            (p, cost, scale, None)
        }
        Source::Map(dir) => {
            // The rasters must have the size map.json declares (checked from headers).
            let file = MapFile::read(dir)?;
            let limits = raster::ImageLimits::exactly("map's mask", file.width, file.height);
            plan_mask(
                &dir.join(MASK_PNG),
                Some(dir.join(MOSAIC_PNG)),
                req,
                &waypoint_cfg,
                &limits,
            )?
        }
    };
    if let Some(path) = &req.save_cost {
        npy::write_npy_f64(path, &cost)?;
    }
    if let Some(path) = &req.plot {
        let img = plan_figure(&PlanFigure {
            background: background.as_ref(),
            cost: &cost,
            scale,
            path: &result.path,
            waypoints: &result.waypoints,
        })?;
        save_png(&img, path)?;
    }
    if json {
        let o = json!({
            "path_cost": result.path_cost,
            "path": result.path,
            "waypoints": result.waypoints,
            "grid": {"width": cost.width, "height": cost.height, "scale": scale},
        });
        println!("{o}");
    } else {
        println!(
            "path cost {:.4} over {} cells of a {}×{} grid (scale {scale}); {} waypoints:",
            result.path_cost,
            result.cells.len(),
            cost.width,
            cost.height,
            result.waypoints.len()
        );
        for w in &result.waypoints {
            println!("  {:.1}, {:.1}", w[0], w[1]);
        }
    }
    Ok(())
}
