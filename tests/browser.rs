//! The report in a real browser: headless Chromium (Debian `chromium` + `chromium-driver`)
//! loads the sample report with every figure kind and we check, through WebDriver:
//!
//! - the page loads (`readyState` complete, the title is the report's);
//! - every `<figure>` holds an inline `<svg>` that lays out with a real size, has drawn
//!   shapes and text, and no text sticks out of its figure; no two horizontal texts of a
//!   figure overlap (the layout's text widths are estimates: the browser is the judge);
//! - the browser log has no SEVERE entry (console errors, uncaught exceptions, failed
//!   loads: the page's Content-Security-Policy turns any fetch into such an entry) and the
//!   Resource Timing list is empty (nothing was fetched);
//! - a full-page screenshot decodes as a PNG of the viewport's size, and inside every
//!   figure's rectangle it has ink and palette colour (the figure really painted).
//!
//! The report and `screenshot.png` stay in `target/tmp/ehva-report-browser/` for a look.
//! Without the browser the test prints a notice and passes, unless `EHVA_REQUIRE_BROWSER=1`.

pub(crate) mod support;

use serde_json::Value;
use support::{browser_paths, png, Driver};

const PAGE_SCRIPT: &str = r#"
const out = {
  ready: document.readyState, title: document.title,
  innerWidth: window.innerWidth, innerHeight: window.innerHeight,
  scrollHeight: document.documentElement.scrollHeight, dpr: window.devicePixelRatio,
  resources: performance.getEntriesByType('resource').map(e => e.name),
};
out.figures = Array.from(document.querySelectorAll('figure')).map(f => {
  const s = f.querySelector('svg');
  if (!s) return { id: f.id, svg: false };
  const r = s.getBoundingClientRect();
  const b = s.getBBox();
  const outside = [], overlaps = [];
  const boxes = [];
  s.querySelectorAll('text').forEach(t => {
    const txt = t.textContent.trim();
    if (!txt) return;
    const q = t.getBoundingClientRect();
    if (q.left < r.left - 1 || q.right > r.right + 1 || q.top < r.top - 1 || q.bottom > r.bottom + 1)
      outside.push(txt);
    if (!t.hasAttribute('transform')) boxes.push([txt, q]);
  });
  for (let i = 0; i < boxes.length; i++) for (let j = i + 1; j < boxes.length; j++) {
    const [ta, a] = boxes[i], [tb, c] = boxes[j];
    const w = Math.min(a.right, c.right) - Math.max(a.left, c.left);
    const h = Math.min(a.bottom, c.bottom) - Math.max(a.top, c.top);
    if (w > 1 && h > 0.25 * Math.min(a.height, c.height)) overlaps.push(ta + ' | ' + tb);
  }
  return {
    id: f.id, svg: true, x: r.left + window.scrollX, y: r.top + window.scrollY,
    w: r.width, h: r.height, bbw: b.width, bbh: b.height,
    texts: s.querySelectorAll('text').length,
    shapes: s.querySelectorAll('polyline,circle,rect,line,polygon').length,
    outside, overlaps, title: (s.querySelector('title') || {}).textContent || '',
  };
});
return out;
"#;

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

#[test]
fn report_renders_in_headless_chromium() {
    let (chromium, driver) = browser_paths();
    if !chromium.exists() || !driver.exists() {
        let msg = format!(
            "browser test skipped: {} or {} missing (Debian packages chromium, chromium-driver)",
            chromium.display(),
            driver.display()
        );
        if std::env::var("EHVA_REQUIRE_BROWSER").as_deref() == Ok("1") {
            panic!("{msg}, and EHVA_REQUIRE_BROWSER=1");
        }
        eprintln!("{msg}");
        println!("{msg}");
        return;
    }

    let base = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("ehva-report-browser");
    let _ = std::fs::remove_dir_all(&base);
    let report_dir = base.join("report");
    let profile = base.join("profile");
    std::fs::create_dir_all(&profile).unwrap();
    let report = ehva_report::demo::sample_report().expect("sample report");
    let n_figures = report.figure_count();
    assert!(n_figures >= 9, "the sample has every figure kind");
    let files = report.write(&report_dir).expect("write report");
    let index = files.index_html.canonicalize().unwrap();

    let d = Driver::start(&chromium, &driver, &profile).expect("start chromedriver");
    d.navigate(&format!("file://{}", index.display()))
        .expect("load the page");
    let page = d.execute(PAGE_SCRIPT).expect("inspect the page");

    assert_eq!(page["ready"], "complete");
    assert_eq!(page["title"], "ehva report gallery: synthetic study");
    let figures = page["figures"].as_array().expect("figures");
    assert_eq!(figures.len(), n_figures, "every figure is in the DOM");
    for f in figures {
        let id = f["id"].as_str().unwrap_or("?");
        assert_eq!(f["svg"], true, "{id}: inline svg");
        assert!(
            num(&f["w"]) > 300.0 && num(&f["h"]) > 200.0,
            "{id}: laid out at {}x{}",
            f["w"],
            f["h"]
        );
        assert!(
            num(&f["bbw"]) > 100.0 && num(&f["bbh"]) > 100.0,
            "{id}: drawn content {}x{}",
            f["bbw"],
            f["bbh"]
        );
        assert!(f["texts"].as_u64().unwrap_or(0) >= 5, "{id}: text");
        assert!(f["shapes"].as_u64().unwrap_or(0) >= 5, "{id}: shapes");
        assert!(
            !f["title"].as_str().unwrap_or("").is_empty(),
            "{id}: svg title"
        );
        assert_eq!(
            f["outside"],
            Value::Array(vec![]),
            "{id}: text outside the figure"
        );
        assert_eq!(
            f["overlaps"],
            Value::Array(vec![]),
            "{id}: overlapping text"
        );
    }
    assert_eq!(page["resources"], Value::Array(vec![]), "nothing fetched");

    // Whole page in one viewport, then the screenshot.
    let height = (num(&page["scrollHeight"]) as u32).clamp(800, 16000);
    d.set_window(1280, height).expect("resize");
    let view = d.execute(PAGE_SCRIPT).expect("inspect again");
    let shot = d.screenshot().expect("screenshot");
    let log = d.browser_log().expect("browser log");

    // The same checks must catch a broken page: overflowing and overlapping text, a script
    // error, a failed load.
    let broken = base.join("broken.html");
    std::fs::write(
        &broken,
        r#"<!DOCTYPE html><html><head><title>broken</title></head><body>
<figure id="bad"><svg width="300" height="200" viewBox="0 0 300 200" xmlns="http://www.w3.org/2000/svg">
<text x="10" y="50" font-size="14">overlapping one</text><text x="20" y="52" font-size="14">overlapping two</text>
<text x="250" y="100" font-size="14">sticks out on the right</text></svg></figure>
<img src="missing-image.png"><script>console.error("deliberate"); undefinedFunction();</script>
</body></html>"#,
    )
    .unwrap();
    d.navigate(&format!(
        "file://{}",
        broken.canonicalize().unwrap().display()
    ))
    .expect("load the broken page");
    let bad = d.execute(PAGE_SCRIPT).expect("inspect the broken page");
    let bad_log = d.browser_log().expect("browser log of the broken page");
    drop(d);
    let _ = std::fs::remove_dir_all(&profile);
    let f = &bad["figures"][0];
    assert_eq!(
        f["outside"],
        serde_json::json!(["sticks out on the right"]),
        "{f}"
    );
    assert_eq!(f["overlaps"].as_array().map(|a| a.len()), Some(1), "{f}");
    let bad_severe = bad_log.iter().filter(|e| e["level"] == "SEVERE").count();
    assert!(
        bad_severe >= 3,
        "console error, exception and failed load logged: {bad_log:?}"
    );
    let severe: Vec<&Value> = log.iter().filter(|e| e["level"] == "SEVERE").collect();
    assert!(severe.is_empty(), "console errors: {severe:?}");

    let shot_path = base.join("screenshot.png");
    std::fs::write(&shot_path, &shot).unwrap();
    assert!(shot.len() > 50_000, "screenshot of {} bytes", shot.len());
    let img = png::decode(&shot).expect("screenshot decodes as PNG");
    let dpr = num(&view["dpr"]);
    assert_eq!(
        img.width as f64,
        (num(&view["innerWidth"]) * dpr).round(),
        "screenshot width"
    );
    assert_eq!(
        img.height as f64,
        (num(&view["innerHeight"]) * dpr).round(),
        "screenshot height"
    );
    assert_eq!(img.pixel(2, 2), [255, 255, 255], "white page background");
    let mut colours = std::collections::HashSet::new();
    for p in img.rgb.iter().step_by(7) {
        colours.insert(*p);
    }
    assert!(
        colours.len() > 100,
        "{} distinct colours: blank page?",
        colours.len()
    );
    let mut checked = 0;
    for f in view["figures"].as_array().unwrap() {
        let id = f["id"].as_str().unwrap_or("?");
        let (x0, y0) = ((num(&f["x"]) * dpr) as usize, (num(&f["y"]) * dpr) as usize);
        let (w, h) = ((num(&f["w"]) * dpr) as usize, (num(&f["h"]) * dpr) as usize);
        if y0 + h > img.height || x0 + w > img.width {
            continue; // below the viewport (page longer than the window cap)
        }
        let (mut ink, mut colour, mut total) = (0usize, 0usize, 0usize);
        for y in (y0..y0 + h).step_by(2) {
            for x in (x0..x0 + w).step_by(2) {
                let [r, g, b] = img.pixel(x, y);
                total += 1;
                if r.min(g).min(b) < 200 {
                    ink += 1;
                }
                if r.max(g).max(b) - r.min(g).min(b) > 80 {
                    colour += 1;
                }
            }
        }
        assert!(ink * 100 > total, "{id}: {ink} of {total} pixels inked");
        assert!(colour >= 50, "{id}: {colour} coloured pixels");
        checked += 1;
    }
    assert!(
        checked >= n_figures - 1,
        "figures checked in the screenshot: {checked}"
    );
    println!(
        "browser test: {} figures rendered, {} log entries, screenshot {}x{} at {}",
        n_figures,
        log.len(),
        img.width,
        img.height,
        shot_path.display()
    );
}
