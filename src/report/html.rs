//! `report.html`: one self-contained page that works offline — no CDN, no
//! network, no external file. It holds:
//!
//! * an interactive 3D view of both coloured clouds (a `<canvas>` drawn by
//!   a small hand-written WebGL viewer in inline JavaScript: drag to orbit,
//!   wheel to zoom, click a defect row to centre on it, double-click to
//!   reset), the points embedded as base64 little-endian `Float32Array`
//!   positions and `Uint8Array` colours, at most [`MAX_VIEWER_POINTS`] in
//!   total (every changed point first, up to half the budget, matched points
//!   evenly thinned for the rest), defect boxes as lines;
//! * the defect table, filled by the script from the embedded JSON;
//! * alignment, threshold, metrics (when given), inputs and timings;
//! * the PNG views as `data:` URIs and the histogram SVG inline.
//!
//! Every text from outside (file paths above all) is HTML-escaped; the
//! embedded JSON escapes `<`, `>` and `&` so it cannot close its script.
//!
//! What the script leaves for checks: `data-rendered="N points"` on the
//! canvas after the first WebGL draw without a GL error, `data-lit-pixels`
//! (pixels that differ from the background, read back from the drawing
//! buffer), `data-filled="N"` on the defect table. Without WebGL the canvas
//! area says so (`data-rendered="unavailable"`); if the script fails, it
//! says that and why (`data-error`).

use std::fmt::Write;

use nalgebra::{Point3, Vector3};
use serde_json::{Value, json};

use super::ReportInputs;
use super::colour;
use super::raster::View;

/// Most points embedded in the page (both clouds together): about 3 MB of
/// base64, so the page stays a few megabytes.
pub const MAX_VIEWER_POINTS: usize = 200_000;

/// What the page shows beyond the comparison itself.
pub struct Page<'a> {
    /// The comparison and its inputs.
    pub inputs: &'a ReportInputs<'a>,
    /// One colour per reference point.
    pub reference_colours: &'a [[u8; 3]],
    /// One colour per current point.
    pub current_colours: &'a [[u8; 3]],
    /// The PNG views.
    pub views: &'a [(View, Vec<u8>)],
    /// The histogram, SVG text.
    pub histogram_svg: &'a str,
}

/// Escapes text for HTML element content and quoted attribute values.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Standard base64 (RFC 4648, with padding).
pub fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], chunk.get(1).copied().unwrap_or(0), chunk.get(2).copied().unwrap_or(0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(char::from(ALPHABET[((n >> (18 - 6 * k)) & 63) as usize]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// JSON that is safe inside `<script>`: `<`, `>` and `&` only occur in
/// strings, where `\u003c` and friends mean the same.
fn script_json(value: &Value) -> String {
    value.to_string().replace('<', "\\u003c").replace('>', "\\u003e").replace('&', "\\u0026")
}

/// Which points the viewer embeds: `(reference indices, current indices)`,
/// ascending. All when they fit `budget`; otherwise every changed point
/// (evenly thinned if they alone exceed half the budget) and matched points
/// evenly thinned to fill the rest.
pub fn select_points(reference_changed: &[bool], current_changed: &[bool], budget: usize) -> (Vec<usize>, Vec<usize>) {
    let total = reference_changed.len() + current_changed.len();
    let changed = reference_changed.iter().chain(current_changed).filter(|c| **c).count();
    let matched = total - changed;
    let (keep_changed, keep_matched) = if total <= budget {
        (changed, matched)
    } else {
        let keep_changed = changed.min(budget / 2);
        (keep_changed, (budget - keep_changed).min(matched))
    };
    // Element i of a set of n is kept when ⌊(i+1)k/n⌋ > ⌊ik/n⌋: exactly k, evenly spread.
    let keeps = |i: usize, k: usize, n: usize| (i + 1) * k / n > i * k / n;
    let (mut seen_changed, mut seen_matched) = (0usize, 0usize);
    let mut pick = |flags: &[bool]| -> Vec<usize> {
        let mut out = Vec::new();
        for (index, &c) in flags.iter().enumerate() {
            let keep = if c {
                seen_changed += 1;
                keeps(seen_changed - 1, keep_changed, changed)
            } else {
                seen_matched += 1;
                keeps(seen_matched - 1, keep_matched, matched)
            };
            if keep {
                out.push(index);
            }
        }
        out
    };
    let reference = pick(reference_changed);
    let current = pick(current_changed);
    (reference, current)
}

/// The `q` and `1 − q` quantiles of one axis.
fn quantile_span(mut values: Vec<f64>, q: f64) -> Option<(f64, f64)> {
    let last = values.len().checked_sub(1)?;
    let lo = *values.select_nth_unstable_by(((last as f64) * q) as usize, f64::total_cmp).1;
    let hi = *values.select_nth_unstable_by(((last as f64) * (1.0 - q)).ceil() as usize, f64::total_cmp).1;
    Some((lo, hi))
}

/// The embedded data: points relative to `center_m`, colours, defects.
fn viewer_data(page: &Page<'_>) -> Value {
    let inputs = page.inputs;
    let comparison = inputs.comparison;
    let (reference_kept, current_kept) =
        select_points(&comparison.reference.changed, &comparison.current.changed, MAX_VIEWER_POINTS);
    let selected: Vec<(Point3<f64>, [u8; 3])> = reference_kept
        .iter()
        .filter_map(|&i| Some((*inputs.reference.positions.get(i)?, *page.reference_colours.get(i)?)))
        .chain(
            current_kept
                .iter()
                .filter_map(|&i| Some((*inputs.current_aligned.positions.get(i)?, *page.current_colours.get(i)?))),
        )
        .filter(|(p, _)| p.coords.iter().all(|v| v.is_finite()))
        .collect();
    // Centre and size from the middle 99 % on each axis, so outliers do not set the view.
    let axis = |k: usize| quantile_span(selected.iter().map(|(p, _)| p[k]).collect(), 0.005);
    let (center, radius_m) = match (axis(0), axis(1), axis(2)) {
        (Some(x), Some(y), Some(z)) => {
            let lo = Vector3::new(x.0, y.0, z.0);
            let hi = Vector3::new(x.1, y.1, z.1);
            (Point3::from((lo + hi) / 2.0), ((hi - lo).norm() / 2.0).max(1e-3))
        }
        _ => (Point3::origin(), 1.0),
    };
    let mut positions = Vec::with_capacity(selected.len() * 12);
    let mut colours = Vec::with_capacity(selected.len() * 3);
    for (p, c) in &selected {
        for (v, c) in p.coords.iter().zip(center.coords.iter()) {
            positions.extend_from_slice(&((v - c) as f32).to_le_bytes());
        }
        colours.extend_from_slice(c);
    }
    let total = inputs.reference.len() + inputs.current_aligned.len();
    let thinning = (total as f64 / selected.len().max(1) as f64).sqrt();
    let relative = |p: &Point3<f64>| [p.x - center.x, p.y - center.y, p.z - center.z];
    let defects: Vec<Value> = comparison
        .defects
        .iter()
        .map(|d| {
            let b = &d.bounding_box;
            let overlay = super::raster::BoxOverlay {
                center: b.center,
                axes: b.axes,
                half_extents_m: b.half_extents_m,
                id: d.id,
                colour: colour::defect_colour(d.kind),
            };
            let e = b.extents_m();
            json!({
                "id": d.id,
                "kind": d.kind.name(),
                "centroid_m": [d.centroid.x, d.centroid.y, d.centroid.z],
                "size_m": [e.x, e.y, e.z],
                "points": d.point_count(),
                "reference_points": d.reference_points.len(),
                "current_points": d.current_points.len(),
                "area_m2": d.area_m2,
                "max_deviation_m": d.max_deviation_m,
                "mean_deviation_m": d.mean_deviation_m,
                "colour": overlay.colour,
                "corners": overlay.corners().iter().map(relative).collect::<Vec<_>>(),
                "center": relative(&d.centroid),
            })
        })
        .collect();
    json!({
        "points": selected.len(),
        "total_points": total,
        "center_m": [center.x, center.y, center.z],
        "radius_m": radius_m,
        "spacing_m": comparison.threshold.spacing_m * thinning,
        "positions": base64(&positions),
        "colours": base64(&colours),
        "defects": defects,
    })
}

fn row(out: &mut String, key: &str, value: &str) {
    let _ = write!(out, "<tr><th>{}</th><td>{}</td></tr>", escape(key), escape(value));
}

fn swatch(rgb: [u8; 3]) -> String {
    format!("<span class=\"swatch\" style=\"background:rgb({},{},{})\"></span>", rgb[0], rgb[1], rgb[2])
}

/// The whole page.
pub fn render(page: &Page<'_>) -> String {
    let inputs = page.inputs;
    let comparison = inputs.comparison;
    let r = inputs.registration;
    let t = &comparison.threshold;
    let data = viewer_data(page);
    let shown = data["points"].as_u64().unwrap_or(0);
    let total = data["total_points"].as_u64().unwrap_or(0);

    let mut html = String::with_capacity(4 << 20);
    let title = format!("twinspect comparison: {} vs {}", inputs.current_file.path, inputs.reference_file.path);
    let _ = write!(
        html,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n",
        escape(&title)
    );
    let _ = writeln!(
        html,
        "<header><h1>Inspection report</h1><p>reference <code>{}</code> ← current <code>{}</code></p>\
         <p class=\"summary\">{} defect(s); threshold {:.4} m; alignment scale {:.5}, RMSE {:.4} m{}</p></header>",
        escape(&inputs.reference_file.path),
        escape(&inputs.current_file.path),
        comparison.defects.len(),
        t.normal_m,
        r.scale,
        r.rmse_m,
        if r.converged { "" } else { " (ICP stopped at its iteration limit)" },
    );

    // 3D view.
    let _ = write!(
        html,
        "<section id=\"view3d\"><h2>3D view</h2>\n<div class=\"viewer-box\">\
         <canvas id=\"viewer\" width=\"960\" height=\"600\">This page needs a browser with canvas support; \
         the PNG views below show the same clouds.</canvas>\
         <div id=\"viewer-note\" class=\"viewer-note\" hidden></div></div>\n\
         <p class=\"legend\">{} only in the current model &nbsp; {} only in the reference &nbsp; \
         {}→{} matched, by deviation up to the threshold &nbsp; boxes: defects. \
         Drag to orbit, wheel to zoom, click a defect row to centre on it, double-click to reset. \
         Showing {shown} of {total} points.</p></section>\n",
        swatch(colour::ONLY_IN_CURRENT),
        swatch(colour::ONLY_IN_REFERENCE),
        swatch(colour::MATCHED_NO_DEVIATION),
        swatch(colour::MATCHED_AT_THRESHOLD),
    );

    // Defects: filled by the script.
    html.push_str(
        "<section><h2>Defects</h2>\n<table id=\"defects\" class=\"grid\"><thead><tr><th>id</th><th>kind</th>\
         <th>centroid (m)</th><th>size (m)</th><th>points</th><th>area (m²)</th><th>max deviation (m)</th></tr>\
         </thead><tbody></tbody></table>\n<p id=\"no-defects\" hidden>No defects: every point matched.</p>\n\
         <noscript><p>The defect table is filled by this page's script; report.json lists the same defects.</p>\
         </noscript></section>\n",
    );

    // Alignment, threshold, metrics.
    let mut alignment = String::new();
    let m = r.reference_from_current.to_homogeneous();
    let matrix: Vec<String> =
        (0..4).map(|i| (0..4).map(|j| format!("{:.6}", m[(i, j)])).collect::<Vec<_>>().join("  ")).collect();
    row(&mut alignment, "scale", &format!("{:.6}", r.scale));
    row(&mut alignment, "RMSE", &format!("{:.5} m", r.rmse_m));
    row(&mut alignment, "inliers", &format!("{:.1} % within {:.4} m", r.inlier_fraction * 100.0, r.inlier_distance_m));
    row(
        &mut alignment,
        "iterations",
        &format!("{}{}", r.iterations, if r.converged { ", converged" } else { ", not converged" }),
    );
    let _ =
        write!(alignment, "<tr><th>reference_from_current</th><td><pre>{}</pre></td></tr>", escape(&matrix.join("\n")));
    let mut threshold = String::new();
    let how = match t.method {
        crate::compare::ThresholdMethod::Automatic { multiplier, floored } => format!(
            "automatic: {multiplier} × noise σ{}",
            if floored { ", raised to the point-spacing floor" } else { "" }
        ),
        crate::compare::ThresholdMethod::Explicit => "given with --threshold-m".to_string(),
    };
    row(&mut threshold, "T_n (local plane)", &format!("{:.4} m", t.normal_m));
    row(&mut threshold, "chosen", &how);
    row(&mut threshold, "T_nn (nearest neighbour)", &format!("{:.4} m", t.gap_m));
    row(&mut threshold, "noise σ", &format!("{:.4} m", t.noise_sigma_m));
    row(&mut threshold, "point spacing", &format!("{:.4} m", t.spacing_m));
    row(&mut threshold, "search cap", &format!("{:.4} m", t.search_cap_m));
    let changed = |c: &[bool]| c.iter().filter(|v| **v).count();
    row(
        &mut threshold,
        "changed points",
        &format!(
            "reference {} of {}, current {} of {}",
            changed(&comparison.reference.changed),
            comparison.reference.changed.len(),
            changed(&comparison.current.changed),
            comparison.current.changed.len()
        ),
    );
    let _ = writeln!(
        html,
        "<section class=\"pair\"><div><h2>Alignment</h2><table class=\"kv\">{alignment}</table></div>\
         <div><h2>Threshold</h2><table class=\"kv\">{threshold}</table></div></section>"
    );
    if let Some(mt) = &inputs.metrics {
        let mut metrics = String::new();
        row(&mut metrics, "point precision", &format!("{:.4}", mt.points.precision));
        row(&mut metrics, "point recall", &format!("{:.4}", mt.points.recall));
        row(&mut metrics, "point F1", &format!("{:.4}", mt.points.f1));
        row(
            &mut metrics,
            "point counts",
            &format!(
                "TP {}, FP {}, FN {}, TN {}",
                mt.points.true_positives,
                mt.points.false_positives,
                mt.points.false_negatives,
                mt.points.true_negatives
            ),
        );
        row(
            &mut metrics,
            "defect precision",
            &format!(
                "{:.4} ({} of {} defects true)",
                mt.defects.precision, mt.defects.predicted_true, mt.defects.predicted
            ),
        );
        row(
            &mut metrics,
            "defect recall",
            &format!(
                "{:.4} ({} of {} changed regions found)",
                mt.defects.recall, mt.defects.regions_found, mt.defects.regions
            ),
        );
        let _ = writeln!(html, "<section><h2>Against ground truth</h2><table class=\"kv\">{metrics}</table></section>");
    }

    // PNG views and the histogram.
    html.push_str("<section><h2>Views</h2>\n<div class=\"views\">");
    for (view, png) in page.views {
        let _ = write!(
            html,
            "<figure><img src=\"data:image/png;base64,{}\" alt=\"{} view\"><figcaption>{} — view_{}.png</figcaption></figure>",
            base64(png),
            escape(view.name),
            escape(view_caption(view.name)),
            escape(view.name)
        );
    }
    html.push_str("</div></section>\n<section><h2>Deviation histogram</h2>\n<div class=\"histogram\">");
    // Plotters writes a bare <svg> element; anything before it (an XML prolog) is dropped.
    let svg = page.histogram_svg.find("<svg").map_or("", |start| &page.histogram_svg[start..]);
    html.push_str(svg);
    html.push_str("</div></section>\n");

    // Inputs and timings.
    let mut files = String::new();
    for (role, f) in [("reference", &inputs.reference_file), ("current", &inputs.current_file)] {
        let _ = write!(
            files,
            "<tr><th>{role}</th><td><code>{}</code></td><td>{}</td><td><code>{}</code></td></tr>",
            escape(&f.path),
            f.points,
            escape(&f.sha256)
        );
    }
    let tm = &inputs.timings;
    let _ = writeln!(
        html,
        "<section><h2>Inputs</h2><table class=\"grid\"><thead><tr><th></th><th>file</th><th>points</th>\
         <th>SHA-256</th></tr></thead><tbody>{files}</tbody></table>\
         <p>Times: read {:.2} s, register {:.2} s, compare {:.2} s.</p></section>",
        tm.read_s, tm.register_s, tm.compare_s
    );

    let _ = write!(
        html,
        "<script type=\"application/json\" id=\"twinspect-data\">{}</script>\n<script>{VIEWER_JS}</script>\n</body>\n</html>\n",
        script_json(&data)
    );
    html
}

fn view_caption(name: &str) -> &'static str {
    match name {
        "front" => "front, looking north",
        "side" => "side, looking west",
        "top" => "top, looking down (north up)",
        "iso" => "oblique, from south-east above",
        _ => "view",
    }
}

const STYLE: &str = r#"
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;margin:0 auto;max-width:1180px;padding:0 16px 40px;color:#1d1f23;background:#fff}
h1{font-size:24px;margin:18px 0 4px}h2{font-size:18px;margin:22px 0 8px}
code,pre{font:13px/1.35 ui-monospace,Menlo,Consolas,monospace;word-break:break-all}pre{margin:0;white-space:pre}
.summary{color:#444}
.viewer-box{position:relative;border:1px solid #ccd;border-radius:6px;overflow:hidden;background:#f7f7f9}
#viewer{display:block;width:100%;height:600px;cursor:grab;touch-action:none}
.viewer-note{position:absolute;inset:0;display:flex;align-items:center;justify-content:center;padding:24px;text-align:center;font-size:17px;color:#602;background:#f7f7f9}
.viewer-note[hidden]{display:none}
.legend{font-size:13px;color:#333}.swatch{display:inline-block;width:12px;height:12px;border-radius:2px;vertical-align:-1px;margin-right:3px}
table{border-collapse:collapse}.grid th,.grid td{border-bottom:1px solid #e3e3ea;padding:4px 10px;text-align:left}
.grid td{font-variant-numeric:tabular-nums}#defects tbody tr{cursor:pointer}#defects tbody tr:hover{background:#f0f4ff}
.kv th{text-align:left;font-weight:600;padding:3px 14px 3px 0;vertical-align:top}.kv td{padding:3px 0}
.pair{display:flex;flex-wrap:wrap;gap:10px 48px}
.kind{font-weight:600}.kind.missing{color:#006e28}.kind.added{color:#96001e}.kind.displaced{color:#7828b4}.kind.deformed{color:#145ac8}
.views{display:grid;grid-template-columns:repeat(auto-fill,minmax(520px,1fr));gap:14px}
figure{margin:0}figure img{width:100%;height:auto;border:1px solid #ddd;border-radius:4px}figcaption{font-size:13px;color:#444}
.histogram svg{max-width:100%;height:auto}
"#;

/// The viewer: WebGL 1, no libraries.
const VIEWER_JS: &str = r#"
(function () {
  'use strict';
  var data = JSON.parse(document.getElementById('twinspect-data').textContent);
  var canvas = document.getElementById('viewer');
  var note = document.getElementById('viewer-note');
  function say(text) { note.textContent = text; note.hidden = false; }
  function fmt(v, digits) { return (typeof v === 'number' && isFinite(v)) ? v.toFixed(digits) : '\u2013'; }
  var focusOn = null;

  // The defect table, from the embedded JSON.
  var table = document.getElementById('defects');
  var tbody = table.tBodies[0];
  data.defects.forEach(function (d) {
    var tr = document.createElement('tr');
    tr.setAttribute('data-defect-id', String(d.id));
    var cells = [
      '#' + d.id,
      d.kind,
      '(' + d.centroid_m.map(function (v) { return fmt(v, 2); }).join(', ') + ')',
      d.size_m.map(function (v) { return fmt(v, 2); }).join(' \u00d7 '),
      String(d.points),
      fmt(d.area_m2, 3),
      fmt(d.max_deviation_m, 3)
    ];
    cells.forEach(function (text, k) {
      var td = document.createElement('td');
      td.textContent = text;
      if (k === 1) { td.className = 'kind ' + d.kind; }
      tr.appendChild(td);
    });
    tr.addEventListener('click', function () { if (focusOn) { focusOn(d); } });
    tbody.appendChild(tr);
  });
  table.setAttribute('data-filled', String(data.defects.length));
  if (data.defects.length === 0) { document.getElementById('no-defects').hidden = false; }

  function bytes(b64) {
    var s = atob(b64), out = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) { out[i] = s.charCodeAt(i); }
    return out;
  }

  var gl = null;
  try {
    var options = { antialias: true, preserveDrawingBuffer: true };
    gl = canvas.getContext('webgl', options) || canvas.getContext('experimental-webgl', options);
  } catch (e) { gl = null; }
  if (!gl) {
    canvas.setAttribute('data-rendered', 'unavailable');
    say('WebGL is not available in this browser, so the interactive 3D view cannot be shown. ' +
        'The PNG views below show the same coloured clouds from four sides.');
    return;
  }

  try {
    var positions = new Float32Array(bytes(data.positions).buffer);
    var colours = bytes(data.colours);
    var count = positions.length / 3;

    function shader(type, source) {
      var s = gl.createShader(type);
      gl.shaderSource(s, source);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) { throw new Error(gl.getShaderInfoLog(s)); }
      return s;
    }
    var program = gl.createProgram();
    gl.attachShader(program, shader(gl.VERTEX_SHADER,
      'attribute vec3 aPos; attribute vec3 aCol;' +
      'uniform mat4 uMvp; uniform float uPointM; uniform float uFocalPx; uniform float uNear; uniform float uRange;' +
      'varying vec3 vCol;' +
      'void main() {' +
      '  vec4 p = uMvp * vec4(aPos, 1.0); gl_Position = p;' +
      '  gl_PointSize = clamp(1.5 * uPointM * uFocalPx / p.w, 1.5, 14.0);' +
      '  float shade = clamp(1.0 - 0.4 * (p.w - uNear) / uRange, 0.55, 1.0);' +
      '  vCol = aCol * shade;' +
      '}'));
    gl.attachShader(program, shader(gl.FRAGMENT_SHADER,
      'precision mediump float; varying vec3 vCol; uniform float uRound;' +
      'void main() {' +
      '  vec2 c = gl_PointCoord - vec2(0.5); float r2 = dot(c, c) * uRound;' +
      '  if (r2 > 0.25) { discard; }' +
      '  gl_FragColor = vec4(vCol * (1.0 - 0.8 * r2), 1.0);' +
      '}'));
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) { throw new Error(gl.getProgramInfoLog(program)); }
    gl.useProgram(program);
    var loc = {
      pos: gl.getAttribLocation(program, 'aPos'), col: gl.getAttribLocation(program, 'aCol'),
      mvp: gl.getUniformLocation(program, 'uMvp'), pointM: gl.getUniformLocation(program, 'uPointM'),
      focal: gl.getUniformLocation(program, 'uFocalPx'), near: gl.getUniformLocation(program, 'uNear'),
      range: gl.getUniformLocation(program, 'uRange'), round: gl.getUniformLocation(program, 'uRound')
    };
    function buffer(array) {
      var b = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, b);
      gl.bufferData(gl.ARRAY_BUFFER, array, gl.STATIC_DRAW);
      return b;
    }
    var pointPos = buffer(positions), pointCol = buffer(colours);
    // Defect boxes: 12 edges each, corner k takes + along axis i where bit i is set.
    var lineP = [], lineC = [];
    data.defects.forEach(function (d) {
      for (var a = 0; a < 8; a++) {
        for (var bit = 0; bit < 3; bit++) {
          var b = a | (1 << bit);
          if (b === a) { continue; }
          [a, b].forEach(function (k) {
            lineP.push(d.corners[k][0], d.corners[k][1], d.corners[k][2]);
            lineC.push(d.colour[0], d.colour[1], d.colour[2]);
          });
        }
      }
    });
    var linePos = buffer(new Float32Array(lineP)), lineCol = buffer(new Uint8Array(lineC));
    var lineCount = lineP.length / 3;

    var radius = data.radius_m;
    var home = { yaw: -1.0, pitch: 0.45, distance: radius * 2.8, target: [0, 0, 0] };
    var cam = { yaw: home.yaw, pitch: home.pitch, distance: home.distance, target: home.target.slice() };
    var fovy = 45 * Math.PI / 180;

    function multiply(a, b) {
      var out = new Float32Array(16);
      for (var c = 0; c < 4; c++) {
        for (var r = 0; r < 4; r++) {
          var s = 0;
          for (var k = 0; k < 4; k++) { s += a[k * 4 + r] * b[c * 4 + k]; }
          out[c * 4 + r] = s;
        }
      }
      return out;
    }
    function normalise(v) { var n = Math.hypot(v[0], v[1], v[2]) || 1; return [v[0] / n, v[1] / n, v[2] / n]; }
    function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
    function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

    var drawn = false;
    function draw() {
      var dpr = window.devicePixelRatio || 1;
      var w = Math.max(1, Math.round(canvas.clientWidth * dpr)), h = Math.max(1, Math.round(canvas.clientHeight * dpr));
      if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
      gl.viewport(0, 0, w, h);
      gl.clearColor(0.969, 0.969, 0.976, 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.enable(gl.DEPTH_TEST);

      // World is ENU (z up); the eye orbits the target.
      var cp = Math.cos(cam.pitch);
      var eye = [cam.target[0] + cam.distance * cp * Math.cos(cam.yaw),
                 cam.target[1] + cam.distance * cp * Math.sin(cam.yaw),
                 cam.target[2] + cam.distance * Math.sin(cam.pitch)];
      var f = normalise([cam.target[0] - eye[0], cam.target[1] - eye[1], cam.target[2] - eye[2]]);
      var s = normalise(cross(f, [0, 0, 1]));
      var u = cross(s, f);
      var view = new Float32Array([s[0], u[0], -f[0], 0, s[1], u[1], -f[1], 0, s[2], u[2], -f[2], 0,
                                   -dot(s, eye), -dot(u, eye), dot(f, eye), 1]);
      var near = Math.max(cam.distance - 2.5 * radius, cam.distance * 0.005), far = cam.distance + 2.5 * radius;
      var t = 1 / Math.tan(fovy / 2);
      var projection = new Float32Array([t / (w / h), 0, 0, 0, 0, t, 0, 0, 0, 0, (far + near) / (near - far), -1,
                                         0, 0, 2 * far * near / (near - far), 0]);
      gl.uniformMatrix4fv(loc.mvp, false, multiply(projection, view));
      gl.uniform1f(loc.pointM, data.spacing_m);
      gl.uniform1f(loc.focal, h / 2 * t);
      gl.uniform1f(loc.near, Math.max(cam.distance - radius, 1e-6));
      gl.uniform1f(loc.range, 2 * radius);

      function attributes(pos, col) {
        gl.bindBuffer(gl.ARRAY_BUFFER, pos);
        gl.enableVertexAttribArray(loc.pos);
        gl.vertexAttribPointer(loc.pos, 3, gl.FLOAT, false, 0, 0);
        gl.bindBuffer(gl.ARRAY_BUFFER, col);
        gl.enableVertexAttribArray(loc.col);
        gl.vertexAttribPointer(loc.col, 3, gl.UNSIGNED_BYTE, true, 0, 0);
      }
      attributes(pointPos, pointCol);
      gl.uniform1f(loc.round, 1);
      gl.drawArrays(gl.POINTS, 0, count);
      if (lineCount > 0) {
        attributes(linePos, lineCol);
        gl.uniform1f(loc.round, 0);
        gl.disable(gl.DEPTH_TEST);
        gl.drawArrays(gl.LINES, 0, lineCount);
      }
      var error = gl.getError();
      if (error !== gl.NO_ERROR) { throw new Error('WebGL error 0x' + error.toString(16)); }
      if (!drawn) {
        drawn = true;
        // Pixels that differ from the background, for a quick check that something showed.
        var pixels = new Uint8Array(w * h * 4);
        gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
        var lit = 0;
        for (var i = 0; i < pixels.length; i += 4) {
          if (Math.abs(pixels[i] - 247) > 6 || Math.abs(pixels[i + 1] - 247) > 6 || Math.abs(pixels[i + 2] - 249) > 6) { lit++; }
        }
        canvas.setAttribute('data-lit-pixels', String(lit));
        canvas.setAttribute('data-rendered', count + ' points');
      }
    }

    var pending = false;
    function redraw() {
      if (pending) { return; }
      pending = true;
      window.requestAnimationFrame(function () {
        pending = false;
        try { draw(); } catch (e) { fail(e); }
      });
    }
    focusOn = function (d) { cam.target = d.center.slice(); cam.distance = Math.max(radius * 0.4, 4 * Math.max.apply(null, d.size_m)); redraw(); };

    var drag = null;
    canvas.addEventListener('pointerdown', function (e) {
      drag = { x: e.clientX, y: e.clientY };
      canvas.setPointerCapture(e.pointerId);
      canvas.style.cursor = 'grabbing';
    });
    canvas.addEventListener('pointermove', function (e) {
      if (!drag) { return; }
      cam.yaw -= (e.clientX - drag.x) * 0.008;
      cam.pitch = Math.max(-1.55, Math.min(1.55, cam.pitch + (e.clientY - drag.y) * 0.008));
      drag = { x: e.clientX, y: e.clientY };
      redraw();
    });
    function release() { drag = null; canvas.style.cursor = 'grab'; }
    canvas.addEventListener('pointerup', release);
    canvas.addEventListener('pointercancel', release);
    canvas.addEventListener('wheel', function (e) {
      e.preventDefault();
      cam.distance = Math.max(radius * 0.02, Math.min(radius * 20, cam.distance * Math.exp(e.deltaY * 0.0015)));
      redraw();
    }, { passive: false });
    canvas.addEventListener('dblclick', function () {
      cam = { yaw: home.yaw, pitch: home.pitch, distance: home.distance, target: home.target.slice() };
      redraw();
    });
    window.addEventListener('resize', redraw);
    draw();
  } catch (e) {
    fail(e);
  }

  function fail(e) {
    var message = (e && e.message) ? e.message : String(e);
    canvas.setAttribute('data-error', message);
    say('The 3D view could not be drawn: ' + message + '. The PNG views below show the same clouds.');
  }
})();
"#;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markup_characters_in_paths_are_escaped() {
        assert_eq!(escape(r#"a<b>&"c"'d"#), "a&lt;b&gt;&amp;&quot;c&quot;&#39;d");
        assert_eq!(escape("plain/path ü.ply"), "plain/path ü.ply");
    }

    #[test]
    fn base64_matches_rfc_4648_test_vectors() {
        for (plain, encoded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(plain.as_bytes()), encoded);
        }
        assert_eq!(base64(&[0xff, 0xfe, 0xfd]), "//79");
    }

    #[test]
    fn embedded_json_cannot_close_its_script_element() {
        let value = json!({ "path": "</script><script>alert(1)</script>&" });
        let text = script_json(&value);
        assert!(!text.contains('<') && !text.contains('>') && !text.contains('&'), "{text}");
        let back: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(back, value);
    }

    #[test]
    fn all_points_are_kept_when_they_fit_and_changed_ones_first_when_they_do_not() {
        let reference = vec![false; 10];
        let current = vec![true; 5];
        let (r, c) = select_points(&reference, &current, 100);
        assert_eq!((r.len(), c.len()), (10, 5));

        // 1000 matched + 40 changed into 100: every changed point, 60 matched evenly.
        let mut reference = vec![false; 1000];
        for flag in reference.iter_mut().step_by(25) {
            *flag = true;
        }
        let current = vec![false; 0];
        let (r, c) = select_points(&reference, &current, 100);
        assert!(c.is_empty());
        assert_eq!(r.len(), 100);
        assert_eq!(r.iter().filter(|&&i| reference[i]).count(), 40);
        // Evenly: no gap between kept matched points much beyond 1000 / 60.
        let matched: Vec<usize> = r.iter().copied().filter(|&i| !reference[i]).collect();
        assert!(matched.windows(2).all(|w| w[1] - w[0] <= 20), "{matched:?}");

        // Too many changed points: half the budget each.
        let reference = vec![true; 500];
        let current = vec![false; 500];
        let (r, c) = select_points(&reference, &current, 100);
        assert_eq!((r.len(), c.len()), (50, 50));
    }
}
