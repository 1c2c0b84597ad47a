//! Tables for the HTML page and the Markdown summary; the parameter table with intervals.

use serde::{Deserialize, Serialize};

use crate::html::{escape, md_escape};
use crate::ticks::format_sig;

/// One table cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Text (escaped on output).
    pub text: String,
    /// Right-aligned, tabular figures.
    pub numeric: bool,
    /// Highlighted (a warning: a parameter at a bound, an unidentifiable one).
    pub warn: bool,
    /// Monospace (symbols, effect names).
    pub code: bool,
}

impl Cell {
    /// Plain text.
    pub fn text(s: impl Into<String>) -> Self {
        Self {
            text: s.into(),
            numeric: false,
            warn: false,
            code: false,
        }
    }
    /// A number with 4 significant digits.
    pub fn number(v: f64) -> Self {
        Self {
            text: format_sig(v, 4),
            numeric: true,
            warn: false,
            code: false,
        }
    }
    /// A symbol or name in monospace.
    pub fn code(s: impl Into<String>) -> Self {
        Self {
            code: true,
            ..Self::text(s)
        }
    }
    /// Marks the cell as a warning.
    pub fn warn(mut self, w: bool) -> Self {
        self.warn = w;
        self
    }
    /// Right-aligns the cell.
    pub fn numeric(mut self) -> Self {
        self.numeric = true;
        self
    }
}

impl From<&str> for Cell {
    fn from(s: &str) -> Self {
        Cell::text(s)
    }
}
impl From<String> for Cell {
    fn from(s: String) -> Self {
        Cell::text(s)
    }
}
impl From<f64> for Cell {
    fn from(v: f64) -> Self {
        Cell::number(v)
    }
}

/// A table with a header row.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Table {
    /// Caption (may be empty).
    pub caption: String,
    /// Column headings.
    pub headers: Vec<String>,
    /// Rows; a short row is padded with empty cells, a long one is cut to the headers.
    pub rows: Vec<Vec<Cell>>,
}

impl Table {
    /// A table with headings.
    pub fn new(headers: &[&str]) -> Self {
        Self {
            caption: String::new(),
            headers: headers.iter().map(|s| s.to_string()).collect(),
            rows: Vec::new(),
        }
    }
    /// Sets the caption.
    pub fn with_caption(mut self, c: impl Into<String>) -> Self {
        self.caption = c.into();
        self
    }
    /// Appends a row.
    pub fn row(mut self, cells: Vec<Cell>) -> Self {
        self.rows.push(cells);
        self
    }

    fn cells(&self) -> impl Iterator<Item = Vec<Cell>> + '_ {
        let n = self.headers.len();
        self.rows.iter().map(move |r| {
            let mut r: Vec<Cell> = r.iter().take(n).cloned().collect();
            while r.len() < n {
                r.push(Cell::text(""));
            }
            r
        })
    }

    /// HTML `<table>`.
    pub fn to_html(&self) -> String {
        let mut s = String::from("<table>\n");
        if !self.caption.is_empty() {
            s.push_str(&format!("<caption>{}</caption>\n", escape(&self.caption)));
        }
        s.push_str("<thead><tr>");
        for h in &self.headers {
            s.push_str(&format!("<th scope=\"col\">{}</th>", escape(h)));
        }
        s.push_str("</tr></thead>\n<tbody>\n");
        for row in self.cells() {
            s.push_str("<tr>");
            for c in row {
                let mut class = Vec::new();
                if c.numeric {
                    class.push("num");
                }
                if c.warn {
                    class.push("warn");
                }
                let attr = if class.is_empty() {
                    String::new()
                } else {
                    format!(" class=\"{}\"", class.join(" "))
                };
                let text = if c.code {
                    format!("<code>{}</code>", escape(&c.text))
                } else {
                    escape(&c.text)
                };
                s.push_str(&format!("<td{attr}>{text}</td>"));
            }
            s.push_str("</tr>\n");
        }
        s.push_str("</tbody>\n</table>\n");
        s
    }

    /// GitHub-flavoured Markdown table (pipes and newlines in cells escaped).
    pub fn to_markdown(&self) -> String {
        let cell = |t: &str| md_escape(t).replace('|', "\\|").replace(['\n', '\r'], " ");
        let mut s = String::new();
        if !self.caption.is_empty() {
            s.push_str(&format!("*{}*\n\n", md_escape(&self.caption)));
        }
        if self.headers.is_empty() {
            return s;
        }
        s.push('|');
        for h in &self.headers {
            s.push_str(&format!(" {} |", cell(h)));
        }
        s.push_str("\n|");
        let numeric: Vec<bool> = (0..self.headers.len())
            .map(|k| {
                !self.rows.is_empty()
                    && self.rows.iter().all(|r| r.get(k).is_none_or(|c| c.numeric))
            })
            .collect();
        for n in &numeric {
            s.push_str(if *n { "---:|" } else { "---|" });
        }
        s.push('\n');
        for row in self.cells() {
            s.push('|');
            for c in row {
                let t = cell(&c.text);
                let t = if c.code && !t.is_empty() {
                    format!("`{}`", c.text.replace('`', "'").replace('|', "\\|"))
                } else {
                    t
                };
                let t = if c.warn && !t.is_empty() {
                    format!("**{t}**")
                } else {
                    t
                };
                s.push_str(&format!(" {t} |"));
            }
            s.push('\n');
        }
        s
    }
}

/// One row of the parameter table: an estimate with its uncertainty. Values SI, in `unit`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParameterRow {
    /// MODEL.md section 5 symbol.
    pub symbol: String,
    /// Estimate.
    pub value: f64,
    /// SI unit symbol.
    pub unit: String,
    /// Standard error (`None`: not available).
    pub stderr: Option<f64>,
    /// 95 % interval (`None`: not available; infinite ends print as `inf`).
    pub ci95: Option<(f64, f64)>,
    /// Flags (`at_bound`, `fixed`, `unidentifiable`, ...): any flag highlights the row.
    pub flags: Vec<String>,
}

impl ParameterRow {
    fn cells(&self) -> Vec<Cell> {
        let warn = !self.flags.is_empty();
        let rel = match self.stderr {
            Some(se) if self.value != 0.0 && se.is_finite() && self.value.is_finite() => {
                Cell::text(format!(
                    "{} %",
                    format_sig(100.0 * se / self.value.abs(), 2)
                ))
                .numeric()
            }
            _ => Cell::text("").numeric(),
        };
        vec![
            Cell::code(&self.symbol),
            Cell::number(self.value),
            Cell::text(&self.unit),
            self.stderr
                .map(Cell::number)
                .unwrap_or_else(|| Cell::text("").numeric()),
            rel,
            match self.ci95 {
                Some((lo, hi)) => {
                    Cell::text(format!("[{}, {}]", format_sig(lo, 4), format_sig(hi, 4))).numeric()
                }
                None => Cell::text("").numeric(),
            },
            Cell::text(self.flags.join(", ")).warn(warn),
        ]
    }
}

/// The parameter table as a [`Table`].
pub fn parameter_table(rows: &[ParameterRow]) -> Table {
    let mut t = Table::new(&[
        "symbol",
        "value",
        "unit",
        "std. error",
        "rel.",
        "95 % interval",
        "flags",
    ]);
    for r in rows {
        t.rows.push(r.cells());
    }
    t
}

/// The parameter table as an HTML `<table>`.
pub fn parameter_table_html(rows: &[ParameterRow]) -> String {
    parameter_table(rows).to_html()
}

/// The parameter table in Markdown.
pub fn parameter_table_markdown(rows: &[ParameterRow]) -> String {
    parameter_table(rows).to_markdown()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows() -> Vec<ParameterRow> {
        vec![
            ParameterRow {
                symbol: "K_QS".into(),
                value: 2.345678e-7,
                unit: "m^2/(s Pa^0.5)".into(),
                stderr: Some(1.2e-9),
                ci95: Some((2.32e-7, 2.37e-7)),
                flags: vec![],
            },
            ParameterRow {
                symbol: "x0S<script>".into(),
                value: 1.0e-5,
                unit: "m".into(),
                stderr: None,
                ci95: Some((0.0, f64::INFINITY)),
                flags: vec!["at_bound".into(), "a|b".into()],
            },
        ]
    }

    #[test]
    fn html_table_is_escaped_and_complete() {
        let h = parameter_table_html(&rows());
        assert!(h.contains("<th scope=\"col\">95 % interval</th>"));
        assert!(h.contains("<code>K_QS</code>"));
        assert!(h.contains("2.346e-7"));
        assert!(h.contains("[2.32e-7, 2.37e-7]"));
        assert!(h.contains("0.51 %"), "{h}");
        assert!(h.contains("x0S&lt;script&gt;"));
        assert!(!h.contains("<script>"));
        assert!(h.contains("[0, inf]"));
        assert!(h.contains("class=\"warn\">at_bound, a|b</td>"));
        assert_eq!(h.matches("<tr>").count(), 3);
    }

    #[test]
    fn markdown_table_escapes_pipes() {
        let m = parameter_table_markdown(&rows());
        let lines: Vec<&str> = m.lines().collect();
        assert_eq!(lines.len(), 4, "{m}");
        assert!(lines[1].starts_with("|---|---:|---|"));
        assert!(m.contains("**at\\_bound, a\\|b**"), "{m}");
        assert!(m.contains("`K_QS`"));
        // every row has the same number of unescaped pipes
        let pipes = |l: &str| l.replace("\\|", "").matches('|').count();
        assert!(lines.iter().all(|l| pipes(l) == 8), "{m}");
    }

    #[test]
    fn ragged_rows_are_padded_and_cut() {
        let t = Table::new(&["a", "b"]).row(vec![Cell::text("1")]).row(vec![
            "1".into(),
            "2".into(),
            "3".into(),
        ]);
        let h = t.to_html();
        assert_eq!(h.matches("<td").count(), 4);
        assert!(!h.contains(">3<"));
    }
}
