//! The legend: its column width, the strip layout under a figure, and the entries.

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{draw_err, rgb, text_width, Area, FONT, LEGEND_SIZE, MUTED, TEXT};
use crate::series::{Glyph, LegendEntry};
use crate::ReportError;

/// Width of the legend column for these rows (0 when there is nothing to show).
pub(crate) fn legend_width(entries: &[LegendEntry], notes: &[String], panel_w: u32) -> u32 {
    if entries.is_empty() && notes.is_empty() {
        return 0;
    }
    let text = entries
        .iter()
        .map(|e| text_width(&e.label, LEGEND_SIZE) + 40)
        .chain(notes.iter().map(|n| text_width(n, LEGEND_SIZE - 1.0) + 12))
        .max()
        .unwrap_or(0)
        + 16;
    (text.max(90) as u32).min(panel_w * 2 / 5)
}

/// A legend laid out in rows: (x, row, item) with items entries then notes.
pub(crate) struct Strip {
    items: Vec<(i32, i32, StripItem)>,
    pub height: i32,
}

enum StripItem {
    Entry(LegendEntry),
    Note(String),
}

const STRIP_ROW: i32 = 22;

pub(crate) fn strip_layout(entries: &[LegendEntry], notes: &[String], width: i32) -> Strip {
    let mut items = Vec::new();
    let (mut x, mut row) = (0, 0);
    let mut place = |w: i32, item: StripItem, x: &mut i32, row: &mut i32| {
        if *x > 0 && *x + w > width {
            *x = 0;
            *row += 1;
        }
        items.push((*x, *row, item));
        *x += w;
    };
    for e in entries {
        let w = 44 + text_width(&e.label, LEGEND_SIZE) + 22;
        place(w, StripItem::Entry(e.clone()), &mut x, &mut row);
    }
    for n in notes {
        let w = text_width(n, LEGEND_SIZE - 1.0) + 26;
        place(w, StripItem::Note(n.clone()), &mut x, &mut row);
    }
    let height = if items.is_empty() {
        0
    } else {
        (row + 1) * STRIP_ROW + 8
    };
    Strip { items, height }
}

pub(crate) fn draw_strip(root: &Area, strip: &Strip, x0: i32, y0: i32) -> Result<(), ReportError> {
    let note_font = TextStyle::from((FONT, LEGEND_SIZE - 1.0).into_font())
        .color(&MUTED)
        .pos(Pos::new(HPos::Left, VPos::Center));
    for (x, row, item) in &strip.items {
        let y = y0 + 4 + row * STRIP_ROW + STRIP_ROW / 2;
        match item {
            StripItem::Entry(e) => draw_legend_entry(root, e, x0 + x, y, i32::MAX)?,
            StripItem::Note(n) => root
                .draw_text(n, &note_font, (x0 + x, y))
                .map_err(draw_err)?,
        }
    }
    Ok(())
}

/// One legend row: glyph from `x` to `x + 26`, text from `x + 34`.
fn draw_legend_entry(
    root: &Area,
    e: &LegendEntry,
    x: i32,
    y: i32,
    text_w: i32,
) -> Result<(), ReportError> {
    let c = rgb(e.color);
    let font = TextStyle::from((FONT, LEGEND_SIZE).into_font())
        .color(&TEXT)
        .pos(Pos::new(HPos::Left, VPos::Center));
    let (gx0, gx1) = (x, x + 26);
    match e.glyph {
        Glyph::Line => {
            root.draw(&PathElement::new(
                vec![(gx0, y), (gx1, y)],
                c.stroke_width(3),
            ))
            .map_err(draw_err)?;
        }
        Glyph::Dashed => {
            for k in 0..3 {
                let a = gx0 + k * 10;
                root.draw(&PathElement::new(
                    vec![(a, y), (a + 6, y)],
                    c.stroke_width(3),
                ))
                .map_err(draw_err)?;
            }
        }
        Glyph::Marker => {
            root.draw(&Circle::new(((gx0 + gx1) / 2, y), 4, c.filled()))
                .map_err(draw_err)?;
        }
        Glyph::LineMarker => {
            root.draw(&PathElement::new(
                vec![(gx0, y), (gx1, y)],
                c.stroke_width(2),
            ))
            .map_err(draw_err)?;
            root.draw(&Circle::new(((gx0 + gx1) / 2, y), 4, c.filled()))
                .map_err(draw_err)?;
        }
        Glyph::Box | Glyph::Band => {
            let alpha = if e.glyph == Glyph::Band { 0.3 } else { 1.0 };
            root.draw(&Rectangle::new(
                [(gx0, y - 7), (gx1, y + 7)],
                c.mix(alpha).filled(),
            ))
            .map_err(draw_err)?;
        }
    }
    let label = if text_w == i32::MAX {
        e.label.clone()
    } else {
        fit_text(&e.label, text_w, LEGEND_SIZE)
    };
    root.draw_text(&label, &font, (x + 34, y)).map_err(draw_err)
}

/// Truncates `text` to fit `width` px at `size`.
pub(crate) fn fit_text(text: &str, width: i32, size: f64) -> String {
    if text_width(text, size) <= width {
        return text.to_string();
    }
    let per = (size / 1.24 * 0.56).max(1.0);
    let n = ((width as f64 / per) as usize).saturating_sub(1).max(1);
    let mut s: String = text.chars().take(n).collect();
    s.push('…');
    s
}

pub(crate) fn draw_legend(
    root: &Area,
    area: &Area,
    entries: &[LegendEntry],
    notes: &[String],
    top_offset: i32,
) -> Result<(), ReportError> {
    let ((x0, y0), (x1, y1)) = {
        let (xr, yr) = area.get_pixel_range();
        ((xr.start, yr.start), (xr.end, yr.end))
    };
    let row = 21;
    let mut y = y0 + top_offset + 10;
    let text_w = x1 - x0 - 44;
    let font = TextStyle::from((FONT, LEGEND_SIZE).into_font())
        .color(&TEXT)
        .pos(Pos::new(HPos::Left, VPos::Center));
    let max_rows = ((y1 - y - 4) / row).max(1) as usize;
    let shown = if entries.len() > max_rows {
        max_rows - 1
    } else {
        entries.len()
    };
    for e in &entries[..shown] {
        draw_legend_entry(root, e, x0 + 10, y, text_w)?;
        y += row;
    }
    if shown < entries.len() {
        let more = format!("… {} more", entries.len() - shown);
        root.draw_text(&more, &font, (x0 + 44, y))
            .map_err(draw_err)?;
        y += row;
    }
    let note_font = TextStyle::from((FONT, LEGEND_SIZE - 1.0).into_font())
        .color(&MUTED)
        .pos(Pos::new(HPos::Left, VPos::Center));
    if !notes.is_empty() {
        y += 4;
    }
    for n in notes {
        if y > y1 - 8 {
            break;
        }
        root.draw_text(
            &fit_text(n, x1 - x0 - 14, LEGEND_SIZE - 1.0),
            &note_font,
            (x0 + 10, y),
        )
        .map_err(draw_err)?;
        y += row - 2;
    }
    Ok(())
}
