//! `deviation_histogram.svg`: how far each point of both clouds lies from
//! the other cloud (the deviation that decided its label), binned, with
//! counts on a log scale — matched points outnumber changed ones by orders
//! of magnitude, and on a linear axis the changed tail would vanish — and
//! the thresholds drawn as vertical lines.
//!
//! SVG rather than plotters' bitmap backend: without the `ttf` feature
//! (which needs fontconfig) or a font file shipped for `ab_glyph`, the
//! bitmap backend cannot draw text, while SVG emits `<text>` and lets the
//! viewer choose the font. The page inlines the SVG; a browser opens the
//! file alone.

use plotters::prelude::*;

/// Bins of the histogram.
pub const BINS: usize = 80;

/// What went wrong while drawing (plotters' own error, as text).
#[derive(Debug, thiserror::Error)]
pub enum HistogramError {
    /// Plotters failed.
    #[error("drawing deviation_histogram.svg: {0}")]
    Draw(String),
}

/// The deviations of both clouds and the thresholds, metres.
#[derive(Debug, Clone, Copy)]
pub struct HistogramInput<'a> {
    /// Reference points: distance to the current cloud.
    pub reference_deviation_m: &'a [f64],
    /// Current points: distance to the reference.
    pub current_deviation_m: &'a [f64],
    /// T_n, the local-plane threshold.
    pub normal_threshold_m: f64,
    /// T_nn, the nearest-neighbour gap threshold.
    pub gap_threshold_m: f64,
}

/// Equal-width bins from 0 to the largest deviation.
#[derive(Debug, Clone, PartialEq)]
pub struct Bins {
    /// Width of a bin, metres.
    pub width_m: f64,
    /// Reference points per bin.
    pub reference: Vec<u64>,
    /// Current points per bin.
    pub current: Vec<u64>,
}

/// Bins |deviation| of both clouds; the range covers every finite value
/// and both thresholds with a little room.
pub fn bin(input: &HistogramInput<'_>) -> Bins {
    let finite = |v: &&f64| v.is_finite();
    let largest = input
        .reference_deviation_m
        .iter()
        .chain(input.current_deviation_m)
        .filter(finite)
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let thresholds =
        [input.normal_threshold_m, input.gap_threshold_m].into_iter().filter(|t| t.is_finite()).fold(0.0f64, f64::max);
    let top_m = largest.max(thresholds * 1.2).max(1e-6) * 1.0001;
    let width_m = top_m / BINS as f64;
    let count = |values: &[f64]| {
        let mut bins = vec![0u64; BINS];
        for v in values.iter().filter(finite) {
            bins[((v.abs() / width_m) as usize).min(BINS - 1)] += 1;
        }
        bins
    };
    Bins { width_m, reference: count(input.reference_deviation_m), current: count(input.current_deviation_m) }
}

/// The histogram as SVG text.
pub fn render_svg(input: &HistogramInput<'_>) -> Result<String, HistogramError> {
    let bins = bin(input);
    let mut svg = String::new();
    draw(input, &bins, &mut svg).map_err(|e| HistogramError::Draw(e.to_string()))?;
    Ok(svg)
}

const REFERENCE_COLOUR: RGBColor = RGBColor(40, 150, 60);
const CURRENT_COLOUR: RGBColor = RGBColor(200, 40, 40);

fn draw(input: &HistogramInput<'_>, bins: &Bins, svg: &mut String) -> Result<(), Box<dyn std::error::Error>> {
    let root = SVGBackend::with_string(svg, (800, 420)).into_drawing_area();
    root.fill(&WHITE)?;
    let top_m = bins.width_m * BINS as f64;
    let most = bins.reference.iter().chain(&bins.current).copied().max().unwrap_or(1).max(1);
    let mut chart = ChartBuilder::on(&root)
        .caption("deviation of every point from the other cloud", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..top_m, (0.7f64..most as f64 * 1.6).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("deviation (m)")
        .y_desc("points (log scale)")
        .y_label_formatter(&|v| format!("{v:.0}"))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    // Two half-width bars per bin: reference left, current right.
    let half = bins.width_m / 2.0;
    for (counts, colour, offset, label) in [
        (&bins.reference, REFERENCE_COLOUR, 0.0, "reference points → current"),
        (&bins.current, CURRENT_COLOUR, half, "current points → reference"),
    ] {
        chart
            .draw_series(counts.iter().enumerate().filter(|(_, c)| **c > 0).map(|(k, c)| {
                let x0 = k as f64 * bins.width_m + offset;
                Rectangle::new([(x0, 0.7), (x0 + half, *c as f64)], colour.mix(0.85).filled())
            }))?
            .label(label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], colour.filled()));
    }
    for (threshold_m, colour, name) in [
        (input.normal_threshold_m, RGBColor(0, 0, 0), "T_n (local plane)"),
        (input.gap_threshold_m, RGBColor(30, 90, 200), "T_nn (nearest neighbour)"),
    ] {
        if threshold_m.is_finite() && threshold_m > 0.0 {
            chart
                .draw_series(LineSeries::new(
                    [(threshold_m, 0.7), (threshold_m, most as f64 * 1.6)],
                    colour.stroke_width(2),
                ))?
                .label(format!("{name} = {threshold_m:.4} m"))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 12, y)], colour.stroke_width(2)));
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(180, 180, 180))
        .label_font(("sans-serif", 13))
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input<'a>(reference: &'a [f64], current: &'a [f64]) -> HistogramInput<'a> {
        HistogramInput {
            reference_deviation_m: reference,
            current_deviation_m: current,
            normal_threshold_m: 0.02,
            gap_threshold_m: 0.05,
        }
    }

    #[test]
    fn every_finite_deviation_is_counted_once_by_its_magnitude() {
        let reference = [0.0, 0.001, -0.001, 0.3, f64::NAN];
        let current = [0.3, f64::INFINITY];
        let bins = bin(&input(&reference, &current));
        assert_eq!(bins.reference.iter().sum::<u64>(), 4);
        assert_eq!(bins.current.iter().sum::<u64>(), 1);
        assert_eq!(bins.reference[0], 3);
        assert_eq!(bins.reference[BINS - 1], 1);
        assert_eq!(bins.current[BINS - 1], 1);
    }

    #[test]
    fn the_svg_is_complete_and_names_both_thresholds() {
        let reference: Vec<f64> = (0..1000).map(|i| f64::from(i % 50) * 0.0004).collect();
        let current: Vec<f64> = (0..1000).map(|i| if i < 20 { 0.25 } else { f64::from(i % 40) * 0.0005 }).collect();
        let svg = render_svg(&input(&reference, &current)).unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"), "{}", &svg[..80.min(svg.len())]);
        assert!(svg.contains("<rect"));
        assert!(svg.contains("T_n (local plane) = 0.0200 m"));
        assert!(svg.contains("T_nn (nearest neighbour) = 0.0500 m"));
        assert!(svg.contains("deviation (m)"));
    }

    #[test]
    fn empty_clouds_still_draw_an_axis_with_the_thresholds() {
        let svg = render_svg(&input(&[], &[])).unwrap();
        assert!(svg.contains("T_n (local plane)"));
    }
}
