//! Byte savings on plotters' SVG text that change nothing drawn.
//!
//! plotters writes one element per line and every attribute on every element: defaults
//! (`opacity="1"`, `stroke="none"`, `stroke-width="1"`), the same font family on every text,
//! font sizes with 15 decimals, and the same colour on thousands of consecutive markers. This
//! pass drops the defaults, moves the common font family and the round line joins onto the
//! root (outlined rectangles keep mitred corners), rounds font sizes to 0.01 px (the only
//! change a renderer can see: glyphs may move by a fraction of a pixel) and puts runs of consecutive shapes with the same
//! fill / stroke / stroke width into a `<g>` carrying them (those three are inherited; opacity
//! is not, and stays on each shape). Element count, order and geometry are unchanged.

/// Attributes a `<g>` passes on to its children that plotters sets per shape.
const INHERITED: [&str; 3] = ["fill", "stroke", "stroke-width"];
/// Shapes plotters writes on one line, self-closed.
const SHAPES: [&str; 4] = ["circle", "polyline", "line", "rect"];
/// Written once on the root instead of on every element.
const ROOT_ATTRS: &str = " font-family=\"sans-serif\" stroke-linejoin=\"round\"";

/// Compacts a plotters SVG document (see the module doc); anything that does not look like
/// plotters' output is passed through unchanged.
pub(crate) fn compact_svg(svg: &str) -> String {
    let Some(root_end) = svg.find('>').filter(|_| svg.starts_with("<svg")) else {
        return svg.to_string();
    };
    let root = &svg[..root_end];
    if root.contains("font-family") || root.contains("stroke-linejoin") {
        return svg.to_string();
    }
    let body = svg[root_end + 1..]
        .replace(" opacity=\"1\"", "")
        .replace(" stroke=\"none\"", "")
        .replace(" stroke-width=\"1\"", "")
        .replace(" font-family=\"sans-serif\"", "");
    let body = round_font_sizes(&body);
    let mut out = String::with_capacity(body.len() + root.len() + 64);
    out.push_str(root);
    out.push_str(ROOT_ATTRS);
    out.push('>');
    group_runs(&body, &mut out);
    out
}

/// `font-size="17.741935483870968"` to `font-size="17.74"`.
fn round_font_sizes(s: &str) -> String {
    const KEY: &str = "font-size=\"";
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(k) = rest.find(KEY) {
        let start = k + KEY.len();
        out.push_str(&rest[..start]);
        rest = &rest[start..];
        let end = rest.find('"').unwrap_or(rest.len());
        match rest[..end].parse::<f64>() {
            Ok(v) if v.is_finite() => {
                let t = format!("{v:.2}");
                out.push_str(t.trim_end_matches('0').trim_end_matches('.'));
            }
            _ => out.push_str(&rest[..end]),
        }
        rest = &rest[end..];
    }
    out.push_str(rest);
    out
}

/// A self-closed one-line shape: tag and attributes in order.
struct Shape<'a> {
    tag: &'a str,
    attrs: Vec<(&'a str, &'a str)>,
}

fn parse_shape(line: &str) -> Option<Shape<'_>> {
    let inner = line.strip_prefix('<')?.strip_suffix("/>")?;
    let (tag, mut rest) = inner.split_once(' ')?;
    if !SHAPES.contains(&tag) {
        return None;
    }
    let mut attrs = Vec::new();
    loop {
        rest = rest.trim_start();
        if rest.is_empty() {
            // Outlined boxes keep their square corners under the root's round joins.
            if tag == "rect" && attrs.iter().any(|(n, _)| *n == "stroke") {
                attrs.push(("stroke-linejoin", "miter"));
            }
            return Some(Shape { tag, attrs });
        }
        let (name, after) = rest.split_once("=\"")?;
        let (value, after) = after.split_once('"')?;
        if name.is_empty() || name.contains([' ', '<', '>', '"']) || value.contains(['<', '>']) {
            return None;
        }
        attrs.push((name, value));
        rest = after;
    }
}

impl<'a> Shape<'a> {
    /// Tag and inherited attributes: shapes with the same key can share a `<g>`.
    fn key(&self) -> (&'a str, Vec<(&'a str, &'a str)>) {
        let inherited = self
            .attrs
            .iter()
            .filter(|(n, _)| INHERITED.contains(n))
            .copied()
            .collect();
        (self.tag, inherited)
    }

    fn write(&self, out: &mut String, skip_inherited: bool) {
        out.push('<');
        out.push_str(self.tag);
        for (n, v) in &self.attrs {
            if skip_inherited && INHERITED.contains(n) {
                continue;
            }
            out.push(' ');
            out.push_str(n);
            out.push_str("=\"");
            // plotters ends every point list with a space.
            out.push_str(if *n == "points" { v.trim_end() } else { v });
            out.push('"');
        }
        out.push_str("/>\n");
    }
}

/// Copies `body` line by line, wrapping runs of at least two consecutive shapes with the
/// same key in a `<g>` that carries their inherited attributes.
fn group_runs(body: &str, out: &mut String) {
    let lines: Vec<&str> = body.split_inclusive('\n').collect();
    let mut i = 0;
    while i < lines.len() {
        let Some(first) = parse_shape(lines[i].trim_end_matches('\n')) else {
            out.push_str(lines[i]);
            i += 1;
            continue;
        };
        let key = first.key();
        let mut run = vec![first];
        while let Some(next) = lines
            .get(i + run.len())
            .and_then(|l| parse_shape(l.trim_end_matches('\n')))
            .filter(|s| s.key() == key)
        {
            run.push(next);
        }
        i += run.len();
        if run.len() < 2 || key.1.is_empty() {
            for s in &run {
                s.write(out, false);
            }
            continue;
        }
        out.push_str("<g");
        for (n, v) in &key.1 {
            out.push(' ');
            out.push_str(n);
            out.push_str("=\"");
            out.push_str(v);
            out.push('"');
        }
        out.push_str(">\n");
        for s in &run {
            s.write(out, true);
        }
        out.push_str("</g>\n");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RAW: &str = "<svg width=\"20\" height=\"10\" viewBox=\"0 0 20 10\" xmlns=\"http://www.w3.org/2000/svg\">
<rect x=\"0\" y=\"0\" width=\"20\" height=\"10\" opacity=\"1\" fill=\"#FFFFFF\" stroke=\"none\"/>
<text x=\"1\" y=\"2\" dy=\"0.5ex\" text-anchor=\"start\" font-family=\"sans-serif\" font-size=\"17.741935483870968\" opacity=\"1\" fill=\"#1E1E1E\">
a &lt; b
</text>
<circle cx=\"1\" cy=\"2\" r=\"3\" opacity=\"1\" fill=\"#0072B2\" stroke=\"none\" stroke-width=\"1\"/>
<circle cx=\"4\" cy=\"5\" r=\"3\" opacity=\"0.5\" fill=\"#0072B2\" stroke=\"none\" stroke-width=\"1\"/>
<circle cx=\"7\" cy=\"8\" r=\"3\" opacity=\"1\" fill=\"#D55E00\" stroke=\"none\" stroke-width=\"1\"/>
<polyline fill=\"none\" opacity=\"1\" stroke=\"#0072B2\" stroke-width=\"2\" points=\"1,2 3,4 \"/>
<polyline fill=\"none\" opacity=\"1\" stroke=\"#0072B2\" stroke-width=\"2\" points=\"5,6 7,8 \"/>
<line opacity=\"1\" stroke=\"#E1E1E1\" stroke-width=\"1\" x1=\"81\" y1=\"313\" x2=\"81\" y2=\"74\"/>
<rect x=\"1\" y=\"1\" width=\"5\" height=\"5\" opacity=\"1\" fill=\"none\" stroke=\"#5A5A5A\"/>
</svg>
";

    #[test]
    fn drops_defaults_groups_runs_and_keeps_every_shape() {
        let c = compact_svg(RAW);
        let expected = "<svg width=\"20\" height=\"10\" viewBox=\"0 0 20 10\" xmlns=\"http://www.w3.org/2000/svg\" font-family=\"sans-serif\" stroke-linejoin=\"round\">
<rect x=\"0\" y=\"0\" width=\"20\" height=\"10\" fill=\"#FFFFFF\"/>
<text x=\"1\" y=\"2\" dy=\"0.5ex\" text-anchor=\"start\" font-size=\"17.74\" fill=\"#1E1E1E\">
a &lt; b
</text>
<g fill=\"#0072B2\">
<circle cx=\"1\" cy=\"2\" r=\"3\"/>
<circle cx=\"4\" cy=\"5\" r=\"3\" opacity=\"0.5\"/>
</g>
<circle cx=\"7\" cy=\"8\" r=\"3\" fill=\"#D55E00\"/>
<g fill=\"none\" stroke=\"#0072B2\" stroke-width=\"2\">
<polyline points=\"1,2 3,4\"/>
<polyline points=\"5,6 7,8\"/>
</g>
<line stroke=\"#E1E1E1\" x1=\"81\" y1=\"313\" x2=\"81\" y2=\"74\"/>
<rect x=\"1\" y=\"1\" width=\"5\" height=\"5\" fill=\"none\" stroke=\"#5A5A5A\" stroke-linejoin=\"miter\"/>
</svg>
";
        assert_eq!(c, expected);
        assert_eq!(compact_svg(&c), c, "a compacted document is left alone");
    }

    #[test]
    fn font_sizes_are_rounded_and_other_text_passes() {
        assert_eq!(
            round_font_sizes("a font-size=\"12.903225806451614\" b font-size=\"16\" c"),
            "a font-size=\"12.9\" b font-size=\"16\" c"
        );
        assert_eq!(round_font_sizes("font-size=\"x\""), "font-size=\"x\"");
        assert_eq!(round_font_sizes("font-size=\"1"), "font-size=\"1");
        assert_eq!(compact_svg("<g/>"), "<g/>", "not an SVG document");
    }

    #[test]
    fn lines_that_are_not_plain_shapes_are_copied() {
        assert!(parse_shape("<circle cx=\"1\"/>").is_some());
        assert!(parse_shape("<circle cx=\"1\">").is_none());
        assert!(parse_shape("<text x=\"1\"/>").is_none());
        assert!(parse_shape("<circle cx=1/>").is_none());
        let odd = "<svg w=\"1\">\n<circle cx=\"1\" fill=\"#000\"/>\n<circle bad/>\n</svg>\n";
        assert_eq!(
            compact_svg(odd),
            "<svg w=\"1\" font-family=\"sans-serif\" stroke-linejoin=\"round\">\n<circle cx=\"1\" fill=\"#000\"/>\n<circle bad/>\n</svg>\n"
        );
    }
}
