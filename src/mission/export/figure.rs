//! `plan.svg`: three panels drawn with plotters — a top view (structure,
//! path, captures, roof coverage), a side view (east–up) and the walls'
//! coverage map unrolled along the perimeter — coloured by usable views per
//! point: red where none, orange below `min_views`, greens at or above it.

use plotters::prelude::*;

use crate::mission::coverage::PointCoverage;
use crate::mission::planner::{MissionPlan, RingKind};
use crate::mission::structure::Face;

/// Renders the figure as SVG text.
pub fn render(plan: &MissionPlan, points: &[PointCoverage]) -> Result<String, String> {
    let mut svg = String::new();
    draw(plan, points, &mut svg).map_err(|e| format!("drawing plan.svg: {e}"))?;
    Ok(svg)
}

fn colour(views: u32, min_views: u32) -> RGBColor {
    if views == 0 {
        RGBColor(190, 20, 20)
    } else if views < min_views {
        RGBColor(240, 140, 0)
    } else {
        let t = (f64::from(views - min_views) / f64::from(2 * min_views.max(1))).min(1.0);
        RGBColor((150.0 * (1.0 - t)) as u8, (200.0 - 90.0 * t) as u8, (80.0 * (1.0 - t)) as u8)
    }
}

fn ring_colour(kind: RingKind) -> RGBColor {
    match kind {
        RingKind::Side => RGBColor(30, 90, 200),
        RingKind::Cap => RGBColor(140, 40, 170),
        RingKind::Nadir => RGBColor(0, 150, 160),
    }
}

/// Cells of the coverage maps (each cell shows the fewest views of the
/// samples in it): fine enough to read, coarse enough to keep the SVG small.
const WALL_CELLS: (usize, usize) = (120, 48);
const ROOF_CELLS: usize = 48;

/// Bins samples into a grid over `[x0, x1] × [y0, y1]`, keeping the fewest
/// views per cell; returns `(x_lo, y_lo, x_hi, y_hi, views)` per filled cell.
fn grid_min_views(
    samples: impl Iterator<Item = (f64, f64, u32)>,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    (nx, ny): (usize, usize),
) -> Vec<(f64, f64, f64, f64, u32)> {
    let mut cells: Vec<Option<u32>> = vec![None; nx * ny];
    let (dx, dy) = ((x1 - x0).max(1e-9) / nx as f64, (y1 - y0).max(1e-9) / ny as f64);
    for (x, y, views) in samples {
        let i = (((x - x0) / dx).floor().max(0.0) as usize).min(nx - 1);
        let j = (((y - y0) / dy).floor().max(0.0) as usize).min(ny - 1);
        let cell = &mut cells[j * nx + i];
        *cell = Some(cell.map_or(views, |v| v.min(views)));
    }
    cells
        .iter()
        .enumerate()
        .filter_map(|(k, cell)| {
            let (i, j) = ((k % nx) as f64, (k / nx) as f64);
            cell.map(|v| (x0 + i * dx, y0 + j * dy, x0 + (i + 1.0) * dx, y0 + (j + 1.0) * dy, v))
        })
        .collect()
}

fn draw(plan: &MissionPlan, points: &[PointCoverage], svg: &mut String) -> Result<(), Box<dyn std::error::Error>> {
    let min_views = plan.spec.min_views;
    let root = SVGBackend::with_string(svg, (1560, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let (title, body) = root.split_vertically(36);
    title.draw(&Text::new(
        format!(
            "{} — {} captures, {} rings, {} sortie(s), {:.0} m, {:.1} min, {:.1} Wh",
            plan.spec.name,
            plan.captures.len(),
            plan.rings.len(),
            plan.sorties.len(),
            plan.path_length_m(),
            plan.flight_time_s() / 60.0,
            plan.energy_wh()
        ),
        (12, 10),
        ("sans-serif", 18).into_font(),
    ))?;
    let panels = body.split_evenly((1, 3));

    // Extent of everything drawn from above, with equal scale on both axes.
    let mut xs: Vec<f64> = plan.captures.iter().map(|c| c.position_enu_m[0]).collect();
    let mut ys: Vec<f64> = plan.captures.iter().map(|c| c.position_enu_m[1]).collect();
    xs.push(plan.home_enu_m[0]);
    ys.push(plan.home_enu_m[1]);
    let [min_e, min_n, max_e, max_n] = plan.solid.footprint.bounds_m();
    xs.extend([min_e, max_e]);
    ys.extend([min_n, max_n]);
    let (x_lo, x_hi) = span(&xs);
    let (y_lo, y_hi) = span(&ys);
    let half = ((x_hi - x_lo).max(y_hi - y_lo) / 2.0) * 1.08 + 1.0;
    let (cx, cy) = ((x_lo + x_hi) / 2.0, (y_lo + y_hi) / 2.0);

    let mut top = ChartBuilder::on(&panels[0])
        .caption("top view (east, north; m)", ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(40)
        .build_cartesian_2d((cx - half)..(cx + half), (cy - half)..(cy + half))?;
    top.configure_mesh().light_line_style(WHITE).draw()?;
    let outline: Vec<(f64, f64)> = plan.solid.footprint.outline_m(72).iter().map(|p| (p.x, p.y)).collect();
    top.draw_series(std::iter::once(Polygon::new(outline.clone(), RGBColor(200, 200, 200).filled())))?;
    // No finer than the samples along either axis, or cells fall between sample rows.
    let spacing_m = (plan.solid.surface_area_m2() / points.len().max(1) as f64).sqrt();
    let cells_along = |extent_m: f64| ROOF_CELLS.min((extent_m / spacing_m).floor().max(1.0) as usize);
    let roof_cells = (cells_along(max_e - min_e), cells_along(max_n - min_n));
    let roof = grid_min_views(
        points
            .iter()
            .filter(|p| p.sample.face == Face::Roof)
            .map(|p| (p.sample.position_m.x, p.sample.position_m.y, p.views)),
        (min_e, max_e),
        (min_n, max_n),
        roof_cells,
    );
    top.draw_series(
        roof.iter().map(|&(x0, y0, x1, y1, v)| Rectangle::new([(x0, y0), (x1, y1)], colour(v, min_views).filled())),
    )?;
    for sortie in &plan.sorties {
        top.draw_series(LineSeries::new(
            sortie.waypoints.iter().map(|w| (w.position_enu_m[0], w.position_enu_m[1])),
            RGBColor(120, 120, 120).stroke_width(1),
        ))?;
    }
    top.draw_series(plan.captures.iter().map(|c| {
        Circle::new((c.position_enu_m[0], c.position_enu_m[1]), 2, ring_colour(plan.rings[c.ring_id].kind).filled())
    }))?;
    top.draw_series(std::iter::once(TriangleMarker::new(
        (plan.home_enu_m[0], plan.home_enu_m[1]),
        7,
        RGBColor(0, 0, 0).filled(),
    )))?;

    let zs: Vec<f64> = plan.captures.iter().map(|c| c.position_enu_m[2]).chain([0.0, plan.solid.height_m]).collect();
    let (_, z_hi) = span(&zs);
    let mut side = ChartBuilder::on(&panels[1])
        .caption("side view (east, up; m)", ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(40)
        .build_cartesian_2d((cx - half)..(cx + half), 0.0..(z_hi * 1.08 + 1.0))?;
    side.configure_mesh().light_line_style(WHITE).draw()?;
    side.draw_series(std::iter::once(Rectangle::new(
        [(min_e, 0.0), (max_e, plan.solid.height_m)],
        RGBColor(200, 200, 200).filled(),
    )))?;
    for sortie in &plan.sorties {
        side.draw_series(LineSeries::new(
            sortie.waypoints.iter().map(|w| (w.position_enu_m[0], w.position_enu_m[2])),
            RGBColor(120, 120, 120).stroke_width(1),
        ))?;
    }
    side.draw_series(plan.captures.iter().map(|c| {
        Circle::new((c.position_enu_m[0], c.position_enu_m[2]), 2, ring_colour(plan.rings[c.ring_id].kind).filled())
    }))?;

    // Walls unrolled: loop position → metres along the perimeter.
    let pieces = plan.solid.footprint.pieces();
    let lengths: Vec<f64> = pieces.iter().map(|p| plan.solid.footprint.piece_length_m(p)).collect();
    let along = |u: f64| {
        let index = (u.floor() as usize).min(lengths.len() - 1);
        lengths[..index].iter().sum::<f64>() + lengths[index] * (u - index as f64)
    };
    let perimeter: f64 = lengths.iter().sum();
    let covered = points.iter().filter(|p| p.views >= min_views).count() as f64 / points.len().max(1) as f64;
    let mut walls = ChartBuilder::on(&panels[2])
        .caption(format!("wall coverage, views ≥ {min_views}: {:.1} % of surface", covered * 100.0), ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(40)
        .build_cartesian_2d(0.0..perimeter.max(1e-3), 0.0..plan.solid.height_m)?;
    walls.configure_mesh().x_desc("along perimeter (m)").y_desc("height (m)").light_line_style(WHITE).draw()?;
    let wall_cells = (
        WALL_CELLS.0.min((perimeter / spacing_m).floor().max(1.0) as usize),
        WALL_CELLS.1.min((plan.solid.height_m / spacing_m).floor().max(1.0) as usize),
    );
    let cells = grid_min_views(
        points.iter().filter(|p| p.sample.face == Face::Side).map(|p| (along(p.sample.u), p.sample.v, p.views)),
        (0.0, perimeter),
        (0.0, plan.solid.height_m),
        wall_cells,
    );
    walls.draw_series(
        cells.iter().map(|&(x0, y0, x1, y1, v)| Rectangle::new([(x0, y0), (x1, y1)], colour(v, min_views).filled())),
    )?;
    let legend = [
        (colour(0, min_views), "no usable view".to_string()),
        (colour(1, min_views.max(2)), format!("fewer than {min_views} views")),
        (colour(min_views, min_views), format!("{min_views} views")),
        (colour(3 * min_views, min_views), format!("{} or more views", 3 * min_views)),
    ];
    for (k, (c, label)) in legend.iter().enumerate() {
        let x = 920 + 160 * k as i32;
        title.draw(&Rectangle::new([(x, 12), (x + 12, 24)], c.filled()))?;
        title.draw(&Text::new(label.clone(), (x + 16, 12), ("sans-serif", 12).into_font()))?;
    }
    root.present()?;
    Ok(())
}

fn span(values: &[f64]) -> (f64, f64) {
    values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)))
}
