//! One self-contained HTML page per study, and its Markdown summary.
//!
//! `index.html` carries its CSS inline and every figure as inline SVG; it needs no script and
//! fetches nothing: a Content-Security-Policy of `default-src 'none'` makes the browser refuse
//! any fetch, so a stray external reference shows as a console error in the browser test
//! instead of silently loading. Each figure is also written beside it as `<name>.svg`, which
//! `summary.md` links (same headings, tables and key-value lists as the page).

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::table::{parameter_table, ParameterRow, Table};
use crate::ReportError;

/// Escapes text for HTML content and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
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

/// Escapes Markdown inline syntax (CommonMark: any ASCII punctuation may be backslashed).
pub fn md_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        if matches!(
            c,
            '\\' | '`' | '*' | '_' | '[' | ']' | '<' | '>' | '#' | '~' | '!'
        ) {
            out.push('\\');
        }
        out.push(c);
    }
    out
}

#[derive(Clone, Debug, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum Block {
    Heading {
        level: u8,
        text: String,
        id: String,
    },
    Paragraph {
        text: String,
    },
    Note {
        text: String,
    },
    List {
        items: Vec<String>,
    },
    Preformatted {
        text: String,
    },
    KeyValues {
        pairs: Vec<(String, String)>,
    },
    Table {
        table: Table,
    },
    Figure {
        name: String,
        number: usize,
        caption: String,
        #[serde(skip)]
        svg: String,
    },
}

/// Builder of a study's report page.
#[derive(Clone, Debug, Default)]
pub struct HtmlReport {
    title: String,
    subtitle: String,
    blocks: Vec<Block>,
    figures: usize,
    headings: usize,
}

/// What [`HtmlReport::write`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReportFiles {
    /// `index.html`
    pub index_html: PathBuf,
    /// `summary.md`
    pub summary_md: PathBuf,
    /// `manifest.json`: title, headings and figure files, for tools.
    pub manifest: PathBuf,
    /// One `.svg` per figure.
    pub figures: Vec<PathBuf>,
}

const CSS: &str = r#"
:root { --fg: #1e1e1e; --muted: #5f5f5f; --rule: #d9d9d9; --head: #f3f5f7; --warn: #fdf0d5; --accent: #0072b2; }
* { box-sizing: border-box; }
body { margin: 0; color: var(--fg); background: #fff; font: 16px/1.5 "DejaVu Sans", "Liberation Sans", Arial, sans-serif; }
header, main, footer, nav { max-width: 1180px; margin: 0 auto; padding: 0 24px; }
header { padding-top: 24px; border-bottom: 2px solid var(--accent); }
h1 { font-size: 28px; margin: 0 0 4px; }
.sub { color: var(--muted); margin: 0 0 14px; }
h2 { font-size: 22px; margin: 34px 0 10px; padding-bottom: 4px; border-bottom: 1px solid var(--rule); }
h3 { font-size: 18px; margin: 24px 0 8px; }
nav.toc { margin-top: 12px; font-size: 15px; }
nav.toc ol { margin: 4px 0; padding-left: 22px; columns: 2; }
nav.toc a { color: var(--accent); text-decoration: none; }
p { margin: 8px 0; max-width: 900px; }
.note { background: var(--warn); border-left: 4px solid #e69f00; padding: 8px 12px; max-width: 900px; }
pre { background: var(--head); padding: 10px 12px; overflow-x: auto; font-size: 14px; }
table { border-collapse: collapse; margin: 10px 0 16px; font-size: 15px; }
caption { text-align: left; color: var(--muted); padding-bottom: 4px; }
th, td { border: 1px solid var(--rule); padding: 4px 10px; vertical-align: top; }
th { background: var(--head); text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
td.warn { background: var(--warn); font-weight: bold; }
table.kv th { white-space: nowrap; }
table.kv td { min-width: 220px; }
code { font-family: "DejaVu Sans Mono", monospace; font-size: 0.92em; }
figure { margin: 16px 0 26px; }
figure .svg { border: 1px solid var(--rule); display: inline-block; max-width: 100%; }
figure svg { display: block; max-width: 100%; height: auto; }
figcaption { color: var(--muted); font-size: 15px; margin-top: 6px; max-width: 1100px; }
figcaption a { color: var(--accent); }
footer { color: var(--muted); font-size: 13px; padding-top: 24px; padding-bottom: 24px; }
@media print { nav.toc { display: none; } figure { break-inside: avoid; } }
"#;

impl HtmlReport {
    /// A report with a title.
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            ..Self::default()
        }
    }

    /// A line under the title (dataset, date, command).
    pub fn subtitle(&mut self, text: impl Into<String>) -> &mut Self {
        self.subtitle = text.into();
        self
    }

    fn heading(&mut self, level: u8, text: String) -> &mut Self {
        self.headings += 1;
        let id = format!("s{}-{}", self.headings, slug(&text));
        self.blocks.push(Block::Heading { level, text, id });
        self
    }

    /// A section heading (`h2`; listed in the contents).
    pub fn section(&mut self, heading: impl Into<String>) -> &mut Self {
        self.heading(2, heading.into())
    }

    /// A subsection heading (`h3`).
    pub fn subsection(&mut self, heading: impl Into<String>) -> &mut Self {
        self.heading(3, heading.into())
    }

    /// A paragraph of plain text.
    pub fn paragraph(&mut self, text: impl Into<String>) -> &mut Self {
        self.blocks.push(Block::Paragraph { text: text.into() });
        self
    }

    /// A highlighted note (a warning, a null result).
    pub fn note(&mut self, text: impl Into<String>) -> &mut Self {
        self.blocks.push(Block::Note { text: text.into() });
        self
    }

    /// A bulleted list.
    pub fn list<I, S>(&mut self, items: I) -> &mut Self
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        self.blocks.push(Block::List {
            items: items.into_iter().map(Into::into).collect(),
        });
        self
    }

    /// Preformatted text (a command line, a log excerpt).
    pub fn preformatted(&mut self, text: impl Into<String>) -> &mut Self {
        self.blocks.push(Block::Preformatted { text: text.into() });
        self
    }

    /// A key-value summary (two-column table).
    pub fn key_values<I, K, V>(&mut self, pairs: I) -> &mut Self
    where
        I: IntoIterator<Item = (K, V)>,
        K: Into<String>,
        V: Into<String>,
    {
        self.blocks.push(Block::KeyValues {
            pairs: pairs
                .into_iter()
                .map(|(k, v)| (k.into(), v.into()))
                .collect(),
        });
        self
    }

    /// A table.
    pub fn table(&mut self, table: Table) -> &mut Self {
        self.blocks.push(Block::Table { table });
        self
    }

    /// The parameter table with intervals.
    pub fn parameter_table(&mut self, rows: &[ParameterRow]) -> &mut Self {
        self.table(parameter_table(rows))
    }

    /// A figure: an SVG document from [`crate::figures`], shown inline and written beside
    /// the page as `<name>.svg` (`name` is reduced to `[a-z0-9_-]`, made unique).
    pub fn figure(
        &mut self,
        name: &str,
        caption: impl Into<String>,
        svg: String,
    ) -> Result<&mut Self, ReportError> {
        let svg = svg.trim_start().to_string();
        if !svg.starts_with("<svg") || !svg.trim_end().ends_with("</svg>") {
            return Err(ReportError::Invalid {
                what: format!("figure '{name}'"),
                reason: "not an SVG document (must start with <svg and end with </svg>)".into(),
            });
        }
        let base = {
            let s = slug(name);
            if s.is_empty() {
                "figure".to_string()
            } else {
                s
            }
        };
        let mut unique = base.clone();
        let mut k = 2;
        while self
            .blocks
            .iter()
            .any(|b| matches!(b, Block::Figure { name, .. } if *name == unique))
        {
            unique = format!("{base}-{k}");
            k += 1;
        }
        self.figures += 1;
        self.blocks.push(Block::Figure {
            name: unique,
            number: self.figures,
            caption: caption.into(),
            svg,
        });
        Ok(self)
    }

    /// Number of figures added.
    pub fn figure_count(&self) -> usize {
        self.figures
    }

    /// The page.
    pub fn to_html(&self) -> String {
        let mut s = String::with_capacity(
            64 * 1024
                + self
                    .blocks
                    .iter()
                    .map(|b| match b {
                        Block::Figure { svg, .. } => svg.len(),
                        _ => 256,
                    })
                    .sum::<usize>(),
        );
        s.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
        s.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n");
        s.push_str(
            "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; style-src 'unsafe-inline'\">\n",
        );
        s.push_str(&format!("<title>{}</title>\n", escape(&self.title)));
        s.push_str("<meta name=\"generator\" content=\"ehva-report\">\n<style>");
        s.push_str(CSS);
        s.push_str("</style>\n</head>\n<body>\n<header>\n");
        s.push_str(&format!("<h1>{}</h1>\n", escape(&self.title)));
        if !self.subtitle.is_empty() {
            s.push_str(&format!(
                "<p class=\"sub\">{}</p>\n",
                escape(&self.subtitle)
            ));
        }
        s.push_str("</header>\n");
        let toc: Vec<(&str, &str)> = self
            .blocks
            .iter()
            .filter_map(|b| match b {
                Block::Heading { level: 2, text, id } => Some((id.as_str(), text.as_str())),
                _ => None,
            })
            .collect();
        if toc.len() > 1 {
            s.push_str("<nav class=\"toc\" aria-label=\"contents\"><ol>\n");
            for (id, text) in toc {
                s.push_str(&format!(
                    "<li><a href=\"#{}\">{}</a></li>\n",
                    escape(id),
                    escape(text)
                ));
            }
            s.push_str("</ol></nav>\n");
        }
        s.push_str("<main>\n");
        for b in &self.blocks {
            match b {
                Block::Heading { level, text, id } => s.push_str(&format!(
                    "<h{level} id=\"{}\">{}</h{level}>\n",
                    escape(id),
                    escape(text)
                )),
                Block::Paragraph { text } => s.push_str(&format!("<p>{}</p>\n", escape(text))),
                Block::Note { text } => {
                    s.push_str(&format!("<p class=\"note\">{}</p>\n", escape(text)))
                }
                Block::List { items } => {
                    s.push_str("<ul>\n");
                    for i in items {
                        s.push_str(&format!("<li>{}</li>\n", escape(i)));
                    }
                    s.push_str("</ul>\n");
                }
                Block::Preformatted { text } => {
                    s.push_str(&format!("<pre>{}</pre>\n", escape(text)))
                }
                Block::KeyValues { pairs } => {
                    s.push_str("<table class=\"kv\">\n<tbody>\n");
                    for (k, v) in pairs {
                        s.push_str(&format!(
                            "<tr><th scope=\"row\">{}</th><td>{}</td></tr>\n",
                            escape(k),
                            escape(v)
                        ));
                    }
                    s.push_str("</tbody>\n</table>\n");
                }
                Block::Table { table } => s.push_str(&table.to_html()),
                Block::Figure {
                    name,
                    number,
                    caption,
                    svg,
                } => {
                    s.push_str(&format!(
                        "<figure id=\"fig-{}\">\n<div class=\"svg\">\n",
                        escape(name)
                    ));
                    s.push_str(svg.trim());
                    s.push_str(&format!(
                        "\n</div>\n<figcaption><b>Figure {number}.</b> {} (<a href=\"{}.svg\">{}.svg</a>)</figcaption>\n</figure>\n",
                        escape(caption),
                        escape(name),
                        escape(name)
                    ));
                }
            }
        }
        s.push_str("</main>\n<footer>Generated by ehva-report. Self-contained: figures are inline SVG; nothing is fetched.</footer>\n</body>\n</html>\n");
        s
    }

    /// The Markdown summary: same headings, text and tables; figures as links to the
    /// `.svg` files beside it.
    pub fn to_markdown(&self) -> String {
        let mut s = format!("# {}\n\n", md_escape(&self.title));
        if !self.subtitle.is_empty() {
            s.push_str(&format!("{}\n\n", md_escape(&self.subtitle)));
        }
        for b in &self.blocks {
            match b {
                Block::Heading { level, text, .. } => s.push_str(&format!(
                    "{} {}\n\n",
                    "#".repeat(*level as usize),
                    md_escape(text)
                )),
                Block::Paragraph { text } => s.push_str(&format!("{}\n\n", md_escape(text))),
                Block::Note { text } => s.push_str(&format!("> **Note:** {}\n\n", md_escape(text))),
                Block::List { items } => {
                    for i in items {
                        s.push_str(&format!("- {}\n", md_escape(i)));
                    }
                    s.push('\n');
                }
                Block::Preformatted { text } => {
                    let fence = if text.contains("```") { "~~~~" } else { "```" };
                    s.push_str(&format!("{fence}\n{text}\n{fence}\n\n"));
                }
                Block::KeyValues { pairs } => {
                    let mut t = Table::new(&["", ""]);
                    t.headers = vec!["quantity".into(), "value".into()];
                    for (k, v) in pairs {
                        t.rows.push(vec![k.as_str().into(), v.as_str().into()]);
                    }
                    s.push_str(&t.to_markdown());
                    s.push('\n');
                }
                Block::Table { table } => {
                    s.push_str(&table.to_markdown());
                    s.push('\n');
                }
                Block::Figure {
                    name,
                    number,
                    caption,
                    ..
                } => s.push_str(&format!(
                    "![Figure {number}: {}]({name}.svg)\n\n*Figure {number}.* {}\n\n",
                    md_escape(caption).replace(['\n', '\r'], " "),
                    md_escape(caption)
                )),
            }
        }
        s
    }

    /// Writes `index.html`, `summary.md`, `manifest.json` and one `.svg` per figure into
    /// `dir` (created if missing). Each file is written to a temporary name and renamed, so a
    /// reader never sees a half-written file.
    pub fn write(&self, dir: impl AsRef<Path>) -> Result<ReportFiles, ReportError> {
        let dir = dir.as_ref();
        std::fs::create_dir_all(dir).map_err(|source| ReportError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let mut figures = Vec::new();
        for b in &self.blocks {
            if let Block::Figure { name, svg, .. } = b {
                let p = dir.join(format!("{name}.svg"));
                write_atomic(&p, svg)?;
                figures.push(p);
            }
        }
        let index_html = dir.join("index.html");
        write_atomic(&index_html, &self.to_html())?;
        let summary_md = dir.join("summary.md");
        write_atomic(&summary_md, &self.to_markdown())?;
        #[derive(Serialize)]
        struct Manifest<'a> {
            format: &'static str,
            title: &'a str,
            subtitle: &'a str,
            blocks: Vec<&'a Block>,
        }
        let manifest = dir.join("manifest.json");
        let m = Manifest {
            format: "ehva-report/1",
            title: &self.title,
            subtitle: &self.subtitle,
            blocks: self
                .blocks
                .iter()
                .filter(|b| matches!(b, Block::Heading { .. } | Block::Figure { .. }))
                .collect(),
        };
        write_atomic(&manifest, &serde_json::to_string_pretty(&m)?)?;
        Ok(ReportFiles {
            index_html,
            summary_md,
            manifest,
            figures,
        })
    }
}

fn write_atomic(path: &Path, text: &str) -> Result<(), ReportError> {
    let io = |source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file_name = path.file_name().and_then(|f| f.to_str()).unwrap_or("out");
    let tmp = path.with_file_name(format!(".{file_name}.tmp"));
    std::fs::write(&tmp, text).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// Lower-case `[a-z0-9_-]` identifier from free text.
fn slug(s: &str) -> String {
    let mut out = String::new();
    for c in s.chars() {
        if c.is_ascii_alphanumeric() || c == '_' {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('-') && !out.is_empty() {
            out.push('-');
        }
    }
    while out.ends_with('-') {
        out.pop();
    }
    out.truncate(60);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::Cell;

    const SVG: &str = "<svg width=\"10\" height=\"10\" viewBox=\"0 0 10 10\" xmlns=\"http://www.w3.org/2000/svg\"><rect x=\"0\" y=\"0\" width=\"10\" height=\"10\"/></svg>";

    fn sample() -> HtmlReport {
        let mut r = HtmlReport::new("Study <A> & \"B\"");
        r.subtitle("dataset bench-lift");
        r.section("Fit").paragraph("k_x < 1 & *bold*?");
        r.key_values([("cost", "1.5"), ("runs", "8")]);
        r.table(Table::new(&["a", "b"]).row(vec![Cell::text("x|y"), Cell::number(2.0)]));
        r.figure("Lift traces!", "lift <sim> vs exp", SVG.to_string())
            .unwrap();
        r.figure("Lift traces!", "again", SVG.to_string()).unwrap();
        r.section("Diagnosis").note("no effect found");
        r.preformatted("ehva fit --out x");
        r.list(["one", "two"]);
        r
    }

    #[test]
    fn html_is_self_contained_and_escaped() {
        let h = sample().to_html();
        assert!(h.starts_with("<!DOCTYPE html>"));
        assert!(h.contains("<title>Study &lt;A&gt; &amp; &quot;B&quot;</title>"));
        assert!(h.contains("<p>k_x &lt; 1 &amp; *bold*?</p>"));
        assert!(h.contains("default-src 'none'"));
        assert!(
            !h.contains("http://")
                || h.matches("http://").count()
                    == h.matches("xmlns=\"http://www.w3.org/2000/svg\"").count()
        );
        assert!(!h.contains("https://"));
        assert!(!h.contains("<script"));
        assert!(!h.contains("<link"));
        assert_eq!(h.matches("<svg").count(), 2);
        assert!(h.contains("id=\"fig-lift-traces\""));
        assert!(h.contains("id=\"fig-lift-traces-2\""));
        assert!(h.contains("<b>Figure 2.</b> again"));
        assert!(h.contains("<a href=\"#s1-fit\">Fit</a>"), "toc");
        assert!(h.contains("<p class=\"note\">no effect found</p>"));
        assert_eq!(h.matches("<figure").count(), h.matches("</figure>").count());
    }

    #[test]
    fn markdown_has_the_same_headings_and_figure_links() {
        let m = sample().to_markdown();
        assert!(m.starts_with("# Study \\<A\\> & \"B\"\n"));
        assert!(m.contains("\n## Fit\n"));
        assert!(m.contains("\n## Diagnosis\n"));
        assert!(m.contains("k\\_x \\< 1 & \\*bold\\*?"));
        assert!(m.contains("](lift-traces.svg)"));
        assert!(m.contains("](lift-traces-2.svg)"));
        assert!(m.contains("| x\\|y | 2 |"), "{m}");
        assert!(m.contains("| cost | 1.5 |"));
        assert!(m.contains("```\nehva fit --out x\n```"));
    }

    #[test]
    fn write_puts_everything_in_the_folder() {
        let dir = std::env::temp_dir().join(format!("ehva-report-html-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let files = sample().write(&dir).unwrap();
        assert!(files.index_html.is_file());
        assert!(files.summary_md.is_file());
        assert_eq!(files.figures.len(), 2);
        for f in &files.figures {
            assert_eq!(std::fs::read_to_string(f).unwrap(), SVG);
        }
        let manifest: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&files.manifest).unwrap()).unwrap();
        assert_eq!(manifest["format"], "ehva-report/1");
        assert_eq!(manifest["blocks"].as_array().unwrap().len(), 4);
        let leftovers: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(leftovers.is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_non_svg_figure_is_refused() {
        let mut r = HtmlReport::new("x");
        assert!(r
            .figure("a", "b", "<script>alert(1)</script>".into())
            .is_err());
        assert!(r.figure("a", "b", "<svg>".into()).is_err());
        assert_eq!(r.figure_count(), 0);
    }

    #[test]
    fn slugs() {
        assert_eq!(slug("Flow: P→A (inflow)"), "flow-p-a-inflow");
        assert_eq!(slug("---"), "");
        assert_eq!(slug("k_x"), "k_x");
    }
}
