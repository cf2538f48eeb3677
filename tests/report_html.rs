//! `report.html` loaded in headless Chromium (Debian's `chromium`): the
//! embedded viewer must run — WebGL draws the clouds (`data-rendered`,
//! `data-lit-pixels` on the canvas) and the script fills the defect table
//! from the embedded JSON — and a screenshot must show a picture, not a
//! blank page; with WebGL switched off the canvas area must say so.
//! Without `chromium` the test fails and says how to install
//! it; `.ci/run` installs it before the tests.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use twinspect::cloud;
use twinspect::compare::synthetic::{SyntheticParams, generate};

const CHROMIUM: &str = "chromium";

/// What chromium printed and how it ended.
struct Run {
    success: bool,
    stdout: String,
    stderr: String,
}

/// Runs chromium headless on `page` with `extra` arguments, killed after
/// two minutes. Output goes to files in `scratch`: the dumped DOM is larger
/// than a pipe's buffer, and an unread pipe would stall chromium.
fn chromium(page: &Path, scratch: &Path, extra: &[String]) -> Run {
    let (stdout_path, stderr_path) = (scratch.join("chromium.stdout"), scratch.join("chromium.stderr"));
    let mut command = Command::new(CHROMIUM);
    command
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--use-gl=swiftshader",
            "--enable-unsafe-swiftshader",
            "--no-first-run",
            "--disable-dev-shm-usage",
            "--virtual-time-budget=5000",
            "--window-size=1280,900",
        ])
        .arg(format!("--user-data-dir={}", scratch.join("profile").display()))
        .args(extra)
        .arg(format!("file://{}", page.display()))
        .stdin(Stdio::null())
        .stdout(File::create(&stdout_path).unwrap())
        .stderr(File::create(&stderr_path).unwrap());
    let mut child = match command.spawn() {
        Ok(child) => child,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => panic!(
            "`{CHROMIUM}` is not installed; this test loads report.html in it. Install Debian's package: \
             `sudo apt-get install -y --no-install-recommends chromium` (or run .ci/run, which installs it)"
        ),
        Err(e) => panic!("cannot start {CHROMIUM}: {e}"),
    };
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if started.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("{CHROMIUM} did not finish within 120 s on {}", page.display());
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    Run {
        success: status.success(),
        stdout: std::fs::read_to_string(stdout_path).unwrap(),
        stderr: std::fs::read_to_string(stderr_path).unwrap(),
    }
}

/// The value of `attribute` in the first tag that contains `marker`.
fn attribute(dom: &str, marker: &str, attribute: &str) -> Option<String> {
    let at = dom.find(marker)?;
    let start = dom[..at].rfind('<')?;
    let end = at + dom[at..].find('>')?;
    let tag = &dom[start..end];
    let key = format!("{attribute}=\"");
    let value_start = tag.find(&key)? + key.len();
    let value_end = value_start + tag[value_start..].find('"')?;
    Some(tag[value_start..value_end].to_string())
}

fn write_report(dir: &Path) -> (PathBuf, serde_json::Value) {
    let pair = generate(&SyntheticParams { points_per_cloud: 20_000, ..SyntheticParams::default() });
    // Markup characters in a path must come out escaped, not as markup.
    let reference_path = dir.join("reference <&>.ply");
    let current_path = dir.join("current.ply");
    cloud::ply::write(&reference_path, &pair.reference).unwrap();
    cloud::ply::write(&current_path, &pair.current).unwrap();
    let out = dir.join("report");
    let output = Command::new(env!("CARGO_BIN_EXE_twinspect"))
        .args(["-q", "compare"])
        .arg(&reference_path)
        .arg(&current_path)
        .arg("--out")
        .arg(&out)
        .arg("--aligned")
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let report = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    (out, report)
}

#[test]
fn the_report_page_draws_the_clouds_with_webgl_and_lists_the_defects_in_headless_chromium() {
    let dir = tempfile::tempdir().unwrap();
    let (out, report) = write_report(dir.path());
    let page = out.join("report.html");
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.contains("reference &lt;&amp;&gt;.ply"), "the path is not escaped");
    assert!(!html.contains("reference <&>.ply"));
    let defects = report["defects"].as_array().unwrap().len();
    assert!(defects >= 3, "{report}");

    let run = chromium(&page, dir.path(), &["--dump-dom".to_string()]);
    let dom = run.stdout;
    assert!(run.success && dom.contains("id=\"viewer\""), "{}", run.stderr);
    let error = attribute(&dom, "id=\"viewer\"", "data-error");
    assert_eq!(error, None, "the viewer script failed");
    let rendered = attribute(&dom, "id=\"viewer\"", "data-rendered").unwrap_or_else(|| {
        panic!("the viewer never drew; canvas tag: {:?}", &dom[dom.find("<canvas").unwrap_or(0)..][..300])
    });
    let points: usize =
        rendered.strip_suffix(" points").unwrap_or_else(|| panic!("data-rendered={rendered:?}")).parse().unwrap();
    // 20 000 points a cloud plus outliers: all of them fit the page's budget.
    assert!(points >= 40_000, "{rendered}");
    let lit: usize = attribute(&dom, "id=\"viewer\"", "data-lit-pixels").unwrap().parse().unwrap();
    assert!(lit > 5_000, "only {lit} pixels differ from the background");
    assert_eq!(attribute(&dom, "id=\"defects\"", "data-filled"), Some(defects.to_string()));
    assert_eq!(dom.matches("data-defect-id=").count(), defects);
    for kind in report["defects"].as_array().unwrap().iter().map(|d| d["kind"].as_str().unwrap()) {
        assert!(dom.contains(&format!("<td class=\"kind {kind}\">{kind}</td>")), "{kind} missing from the table");
    }

    // Without WebGL the canvas area says so instead of staying blank.
    let run = chromium(&page, dir.path(), &["--disable-webgl".to_string(), "--dump-dom".to_string()]);
    assert!(run.success, "{}", run.stderr);
    assert_eq!(attribute(&run.stdout, "id=\"viewer\"", "data-rendered").as_deref(), Some("unavailable"));
    let note_at = run.stdout.find("id=\"viewer-note\"").unwrap();
    let note = &run.stdout[note_at..note_at + run.stdout[note_at..].find("</div>").unwrap()];
    assert!(!note.contains("hidden") && note.contains("WebGL is not available"), "{note}");
    assert_eq!(attribute(&run.stdout, "id=\"defects\"", "data-filled"), Some(defects.to_string()));

    let screenshot = dir.path().join("screenshot.png");
    let run = chromium(&page, dir.path(), &[format!("--screenshot={}", screenshot.display())]);
    assert!(run.success, "{}", run.stderr);
    let mut reader =
        png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&screenshot).unwrap())).read_info().unwrap();
    let mut buffer = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buffer).unwrap();
    let channels = info.color_type.samples();
    let pixels = &buffer[..info.buffer_size()];
    // The canvas spans the middle rows: count colours there and strongly red points (added material).
    let row_bytes = info.width as usize * channels;
    let middle = &pixels[row_bytes * (info.height as usize / 4)..row_bytes * (info.height as usize * 3 / 4)];
    let mut colours: Vec<[u8; 3]> = middle.chunks(channels).map(|p| [p[0], p[1], p[2]]).collect();
    let red = colours.iter().filter(|p| p[0] > 120 && p[1] < 80 && p[2] < 80).count();
    colours.sort_unstable();
    colours.dedup();
    assert!(colours.len() > 200, "the screenshot's middle has only {} colours", colours.len());
    assert!(red > 200, "only {red} red pixels: the added material is not visible");
}
