//! Every kind of report page, written by the real `hexrobust` binary and rendered by
//! headless Chromium in a 1400 px wide window, checked as a reader sees it:
//!
//! - every image has loaded (`naturalWidth > 0`);
//! - the page does not scroll sideways, and no table reaches past the window unless
//!   it sits in a scroll container (`overflow-x: auto` or `scroll`); the Monte Carlo
//!   summaries (`table.summary`) fit without scrolling at all;
//! - every `id` is unique, every in-page link (`href="#…"`) resolves, and the table of
//!   contents (`nav.toc`) is there and lists every `<h2>`;
//! - every page carries the same stylesheet.
//!
//! The findings are gathered by a script added to a copy of each page
//! (`report.browser-check.html`, beside it so that its links resolve) and read back
//! from the DOM that `chromium --dump-dom` prints.
//!
//! Chromium is looked for as `$HEXROBUST_CHROMIUM`, then `chromium`,
//! `chromium-browser` and `google-chrome` on `PATH`. Without it the test is skipped
//! with a message, unless `CI` or `HEXROBUST_REQUIRE_BROWSER` is set (`.ci/run` sets
//! the latter), where a missing browser fails it.
//!
//! A new kind of report is one more entry in [`KINDS`].

use std::path::{Path, PathBuf};
use std::process::Command;

/// One kind of report: its name and how to write it into a fresh directory,
/// returning the pages to check.
struct Kind {
    name: &'static str,
    write: fn(&Path) -> Vec<PathBuf>,
}

const KINDS: &[Kind] = &[
    Kind {
        name: "paper (with its classical margins)",
        write: |d| {
            run(&[
                "run",
                "studies/paper.toml",
                "--backend",
                "cpu",
                "--out",
                s(&d.join("paper")),
            ]);
            vec![d.join("paper/report.html")]
        },
    },
    Kind {
        name: "robustness (Monte Carlo, with its classical margins)",
        write: |d| {
            run(&[
                "run",
                "studies/robustness.toml",
                "--instances",
                "50",
                "--duration-s",
                "2",
                "--backend",
                "cpu",
                "--out",
                s(&d.join("mc")),
            ]);
            vec![d.join("mc/report.html")]
        },
    },
    Kind {
        name: "switching gain",
        write: |d| gain_study(d, "switching_gain"),
    },
    Kind {
        name: "chattering",
        write: |d| gain_study(d, "chattering"),
    },
    Kind {
        name: "gain tolerance ranges",
        write: |d| gain_study(d, "gain_margin"),
    },
    Kind {
        name: "gain sweep (its page and a point's)",
        write: |d| {
            let robustness = Path::new(env!("CARGO_MANIFEST_DIR")).join("studies/robustness.toml");
            let study = d.join("sweep.toml");
            std::fs::write(
                &study,
                format!(
                    "extends = \"{}\"\n\n[sweep]\n\"controllers.smc.eta\" = [0.2, 0.6]\n\"controllers.smc.phi_mm_s\" = {{ from = 10.0, to = 40.0, steps = 2, log = true }}\n",
                    robustness.display().to_string().replace('\\', "\\\\").replace('"', "\\\"")
                ),
            )
            .unwrap();
            run(&[
                "run",
                s(&study),
                "--instances",
                "12",
                "--duration-s",
                "0.5",
                "--backend",
                "cpu",
                "--out",
                s(&d.join("sweep")),
            ]);
            vec![d.join("sweep/report.html"), d.join("sweep/point-000/report.html")]
        },
    },
    Kind {
        name: "sensitivity (Sobol' indices)",
        write: |d| {
            run(&[
                "sensitivity",
                "studies/robustness.toml",
                "--base-samples",
                "8",
                "--duration-s",
                "1",
                "--bootstrap",
                "50",
                "--backend",
                "cpu",
                "--out",
                s(&d.join("sobol")),
            ]);
            vec![d.join("sobol/report.html")]
        },
    },
    Kind {
        name: "worst case (against a sample)",
        write: |d| {
            let sample = d.join("worst-sample");
            run(&[
                "run",
                "studies/robustness.toml",
                "--instances",
                "8",
                "--duration-s",
                "0.6",
                "--backend",
                "cpu",
                "--out",
                s(&sample),
            ]);
            run(&[
                "worst",
                "studies/robustness.toml",
                "--spec",
                "leg error over 0.5 mm",
                "--against",
                s(&sample),
                "--duration-s",
                "0.6",
                "--population",
                "6",
                "--generations",
                "2",
                "--noise-replicates",
                "2",
                "--backend",
                "cpu",
                "--out",
                s(&d.join("worst")),
            ]);
            vec![d.join("worst/report.html")]
        },
    },
    Kind {
        name: "rare failures (subset simulation)",
        write: |d| {
            run(&[
                "rare",
                "studies/rare_failure.toml",
                "--duration-s",
                "0.5",
                "--per-level",
                "20",
                "--max-levels",
                "2",
                "--plain",
                "30",
                "--backend",
                "cpu",
                "--out",
                s(&d.join("rare")),
            ]);
            vec![d.join("rare/report.html")]
        },
    },
    Kind {
        name: "shard merge",
        write: |d| {
            for k in 0..2 {
                run(&[
                    "run",
                    "studies/robustness.toml",
                    "--instances",
                    "20",
                    "--duration-s",
                    "1",
                    "--backend",
                    "cpu",
                    "--shard",
                    &format!("{k}/2"),
                    "--out",
                    s(&d.join(format!("shard{k}"))),
                ]);
            }
            run(&[
                "merge",
                s(&d.join("shard0")),
                s(&d.join("shard1")),
                "--out",
                s(&d.join("merged")),
            ]);
            vec![d.join("merged/report.html")]
        },
    },
];

fn gain_study(d: &Path, name: &str) -> Vec<PathBuf> {
    let out = d.join(name);
    run(&[
        "run",
        &format!("studies/{name}.toml"),
        "--instances",
        "4",
        "--duration-s",
        "1",
        "--backend",
        "cpu",
        "--out",
        s(&out),
    ]);
    vec![out.join("report.html")]
}

fn s(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 temporary path")
}

fn run(args: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_hexrobust"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the binary runs");
    // 3: the report was written whole but a gated spec failed
    assert!(
        o.status.success() || o.status.code() == Some(3),
        "hexrobust {}: {}\n{}",
        args.join(" "),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The script added to each page: on `load`, its findings as JSON in `pre#browser-check`.
const CHECK: &str = r##"
<script>
window.addEventListener('load', () => {
  const vw = document.documentElement.clientWidth;
  const out = { viewport: vw, scroll_width: document.documentElement.scrollWidth,
                images: 0, broken_images: [], wide_tables: [], scrolled_summaries: [],
                duplicate_ids: [], broken_links: [], toc: [], h2: [], styles: [] };
  for (const img of document.images) {
    out.images += 1;
    if (!(img.complete && img.naturalWidth > 0)) out.broken_images.push(img.alt || img.src.slice(0, 60));
  }
  const scrolls = (e) => ['auto', 'scroll'].includes(getComputedStyle(e).overflowX);
  const heading = (t) => {
    for (let e = t; e && e !== document.body; e = e.parentElement)
      for (let p = e.previousElementSibling; p; p = p.previousElementSibling)
        if (/^H[1-3]$/.test(p.tagName)) return p.textContent;
    return '';
  };
  const describe = (t) => (t.className ? 'table.' + t.className : 'table') + ' under “' + heading(t) +
      '” with header “' + ((t.querySelector('tr') || {}).textContent || '').slice(0, 80) + '”';
  for (const t of document.querySelectorAll('table')) {
    const r = t.getBoundingClientRect();
    if (r.right > vw + 0.5 || r.left < -0.5) {
      let ok = false;
      for (let e = t; e && e !== document.body; e = e.parentElement) {
        if (scrolls(e) && e.getBoundingClientRect().right <= vw + 0.5) { ok = true; break; }
      }
      if (!ok) out.wide_tables.push(describe(t) + ' reaches ' + Math.round(r.right) + ' px');
    }
    if (t.classList.contains('summary')) {
      const c = t.parentElement;
      if (c && c.scrollWidth > c.clientWidth + 1)
        out.scrolled_summaries.push(describe(t) + ': ' + c.scrollWidth + ' px in ' + c.clientWidth);
    }
  }
  const seen = new Map();
  for (const e of document.querySelectorAll('[id]')) seen.set(e.id, (seen.get(e.id) || 0) + 1);
  for (const [id, n] of seen) if (n > 1 && id !== 'browser-check') out.duplicate_ids.push(id + ' ×' + n);
  for (const a of document.querySelectorAll('a[href^="#"]')) {
    const id = decodeURIComponent(a.getAttribute('href').slice(1));
    if (!document.getElementById(id)) out.broken_links.push(a.getAttribute('href'));
  }
  for (const a of document.querySelectorAll('nav.toc a')) out.toc.push(a.getAttribute('href'));
  for (const h of document.querySelectorAll('h2')) out.h2.push(h.id ? '#' + h.id : '(no id) ' + h.textContent);
  for (const st of document.querySelectorAll('style')) out.styles.push(st.textContent);
  const pre = document.createElement('pre');
  pre.id = 'browser-check';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>
"##;

fn chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("HEXROBUST_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH")?;
    for dir in std::env::split_paths(&path) {
        for name in ["chromium", "chromium-browser", "google-chrome"] {
            let p = dir.join(name);
            if p.is_file() {
                return Some(p);
            }
        }
    }
    None
}

/// The findings of [`CHECK`] on `page`, rendered by `browser` in a 1400 px window.
fn check_page(browser: &Path, page: &Path, profile: &Path) -> serde_json::Value {
    let html = std::fs::read_to_string(page).unwrap_or_else(|e| panic!("{}: {e}", page.display()));
    let at = html
        .rfind("</body>")
        .unwrap_or_else(|| panic!("{} has no </body>", page.display()));
    let copy = page.with_file_name("report.browser-check.html");
    std::fs::write(&copy, format!("{}{CHECK}{}", &html[..at], &html[at..])).unwrap();
    let url = format!("file://{}", copy.canonicalize().unwrap().display());
    let o = Command::new(browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--window-size=1400,1000",
            "--virtual-time-budget=20000",
            &format!("--user-data-dir={}", profile.display()),
            "--dump-dom",
            &url,
        ])
        .output()
        .expect("chromium runs");
    let dom = String::from_utf8_lossy(&o.stdout);
    let start = dom.find("<pre id=\"browser-check\">").unwrap_or_else(|| {
        panic!(
            "{}: chromium gave no findings (status {}); stderr: {}",
            page.display(),
            o.status,
            String::from_utf8_lossy(&o.stderr)
        )
    }) + "<pre id=\"browser-check\">".len();
    let end = start + dom[start..].find("</pre>").unwrap();
    let text = dom[start..end]
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&amp;", "&");
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}: {text}", page.display()))
}

fn strings(v: &serde_json::Value) -> Vec<String> {
    v.as_array()
        .map(|a| a.iter().filter_map(|x| x.as_str().map(String::from)).collect())
        .unwrap_or_default()
}

/// What is wrong with one page, from its findings; empty when nothing is.
fn problems(f: &serde_json::Value) -> Vec<String> {
    let mut p = Vec::new();
    let (vw, sw) = (
        f["viewport"].as_f64().unwrap(),
        f["scroll_width"].as_f64().unwrap(),
    );
    if sw > vw + 0.5 {
        p.push(format!(
            "the page scrolls sideways: {sw} px wide in a {vw} px window"
        ));
    }
    if f["images"].as_u64() == Some(0) {
        p.push("the page has no images".into());
    }
    for (key, what) in [
        ("broken_images", "image not loaded"),
        (
            "wide_tables",
            "table wider than the window, not in a scroll container",
        ),
        ("scrolled_summaries", "summary table that does not fit"),
        ("duplicate_ids", "id given more than once"),
        ("broken_links", "in-page link to no element"),
    ] {
        for x in strings(&f[key]) {
            p.push(format!("{what}: {x}"));
        }
    }
    let (toc, h2) = (strings(&f["toc"]), strings(&f["h2"]));
    if toc.is_empty() {
        p.push("no table of contents (nav.toc)".into());
    }
    if toc != h2 {
        p.push(format!(
            "the table of contents {toc:?} is not the page's <h2>s {h2:?}"
        ));
    }
    if strings(&f["styles"]).len() != 1 {
        p.push(format!("{} stylesheets, not one", strings(&f["styles"]).len()));
    }
    p
}

#[test]
fn every_report_page_reads_well_in_a_browser() {
    let Some(browser) = chromium() else {
        let required =
            std::env::var_os("CI").is_some() || std::env::var_os("HEXROBUST_REQUIRE_BROWSER").is_some();
        assert!(
            !required,
            "chromium is not installed, and CI or HEXROBUST_REQUIRE_BROWSER is set: install it (Debian: apt-get install chromium) or name it in HEXROBUST_CHROMIUM"
        );
        eprintln!(
            "skipped: the report pages were not checked in a browser: chromium is not installed (Debian: apt-get install chromium; or set HEXROBUST_CHROMIUM)"
        );
        return;
    };
    let dir = std::env::temp_dir().join(format!("hexrobust-browser-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut failures = Vec::new();
    let mut stylesheet: Option<(String, String)> = None;
    for kind in KINDS {
        let pages = (kind.write)(&dir);
        for page in pages {
            let f = check_page(&browser, &page, &dir.join("profile"));
            let name = format!("{} ({})", kind.name, page.strip_prefix(&dir).unwrap().display());
            for p in problems(&f) {
                failures.push(format!("{name}: {p}"));
            }
            if let Some(style) = strings(&f["styles"]).into_iter().next() {
                match &stylesheet {
                    None => stylesheet = Some((name.clone(), style)),
                    Some((first, s)) if *s != style => {
                        failures.push(format!("{name}: its stylesheet differs from that of {first}"))
                    }
                    _ => {}
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    let _ = std::fs::remove_dir_all(&dir);
}
