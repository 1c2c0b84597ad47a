//! The parameter correlation matrix.

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde::{Deserialize, Serialize};

use super::check_len;
use crate::plot::{
    draw_err, draw_figure_title, draw_no_data, fit_text, render_svg, text_width, Area, DESC_SIZE,
    FONT, LEGEND_SIZE, MUTED, TEXT, TICK_SIZE,
};
use crate::ReportError;

/// A parameter correlation matrix.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CorrelationMatrix {
    /// Figure title.
    pub title: String,
    /// Parameter symbols, one per row and column.
    pub names: Vec<String>,
    /// Row-major `n x n` correlations in [-1, 1] (NaN: not available).
    pub values: Vec<Vec<f64>>,
}

/// Diverging colour of a correlation: blue (-1), white (0), vermillion (+1); colour-blind safe.
fn corr_color(r: f64) -> RGBColor {
    if !r.is_finite() {
        return RGBColor(215, 215, 215);
    }
    let r = r.clamp(-1.0, 1.0);
    let (end, t) = if r < 0.0 {
        ((0.0, 114.0, 178.0), -r)
    } else {
        ((213.0, 94.0, 0.0), r)
    };
    let mix = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
    RGBColor(mix(255.0, end.0), mix(255.0, end.1), mix(255.0, end.2))
}

/// Heat map with the value in every cell, a colour bar, and |r| >= 0.95 off the diagonal in
/// bold (nearly collinear parameters).
pub fn correlation_matrix(cm: &CorrelationMatrix) -> Result<String, ReportError> {
    let n = cm.names.len();
    check_len("correlation matrix rows", n, cm.values.len())?;
    for (i, row) in cm.values.iter().enumerate() {
        check_len(format!("correlation matrix row {i}"), n, row.len())?;
    }
    let g = Grid::new(cm);
    render_svg(&cm.title, (g.width, g.height), |root| {
        draw_figure_title(root, &cm.title, g.title_h as u32)?;
        if n == 0 {
            let area = root.margin(g.title_h as u32, 0, 0, 0);
            return draw_no_data(&area, "no parameters");
        }
        g.draw_rows(root, cm)?;
        g.draw_lines(root, n)?;
        g.draw_column_labels(root, &cm.names)?;
        g.draw_colour_bar(root)
    })
}

/// Layout of the heat map: square cells right of the row labels, below the title.
struct Grid {
    /// Cell side, px.
    cell: i32,
    /// Width of the row labels (and height of rotated column labels), px.
    label_w: i32,
    title_h: i32,
    /// Column labels too wide for a cell are written upwards.
    col_labels_rotated: bool,
    /// Side of the whole grid, px.
    grid: i32,
    /// Top-left corner of the grid.
    x0: i32,
    y0: i32,
    width: u32,
    height: u32,
}

impl Grid {
    fn new(cm: &CorrelationMatrix) -> Self {
        let n = cm.names.len();
        let cell = ((560 / n.max(1)) as i32).clamp(36, 72);
        let label_w = cm
            .names
            .iter()
            .map(|s| text_width(s, TICK_SIZE + 1.0))
            .max()
            .unwrap_or(30)
            .min(220)
            + 18;
        let title_h: i32 = if cm.title.is_empty() { 0 } else { 36 };
        let col_labels_rotated = cm.names.iter().any(|s| text_width(s, TICK_SIZE) > cell - 4);
        let bottom_h = if col_labels_rotated { label_w + 10 } else { 34 };
        let grid = cell * n.max(1) as i32;
        Grid {
            cell,
            label_w,
            title_h,
            col_labels_rotated,
            grid,
            x0: label_w + 10,
            y0: title_h + 16,
            width: (label_w + grid + 230).max(520) as u32,
            height: (title_h + 20 + grid + bottom_h + 20).max(260) as u32,
        }
    }

    /// Each row: its label, then its cells with their values.
    fn draw_rows(&self, root: &Area, cm: &CorrelationMatrix) -> Result<(), ReportError> {
        let (x0, y0, cell) = (self.x0, self.y0, self.cell);
        let name_font = TextStyle::from((FONT, TICK_SIZE + 1.0).into_font())
            .color(&TEXT)
            .pos(Pos::new(HPos::Right, VPos::Center));
        for (i, name) in cm.names.iter().enumerate() {
            let yc = y0 + i as i32 * cell + cell / 2;
            root.draw_text(
                &fit_text(name, self.label_w - 14, TICK_SIZE + 1.0),
                &name_font,
                (x0 - 8, yc),
            )
            .map_err(draw_err)?;
            for j in 0..cm.names.len() {
                self.draw_cell(root, i, j, cm.values[i][j])?;
            }
        }
        Ok(())
    }

    /// Cell (i, j): its colour and value, bold when off the diagonal and |r| >= 0.95.
    fn draw_cell(&self, root: &Area, i: usize, j: usize, r: f64) -> Result<(), ReportError> {
        let cell = self.cell;
        let (cx, cy) = (self.x0 + j as i32 * cell, self.y0 + i as i32 * cell);
        root.draw(&Rectangle::new(
            [(cx, cy), (cx + cell, cy + cell)],
            corr_color(r).filled(),
        ))
        .map_err(draw_err)?;
        let txt = if r.is_finite() {
            format!("{:.2}", r)
        } else {
            "–".into()
        };
        let txt = if txt == "-0.00" {
            "0.00".to_string()
        } else {
            txt
        };
        let strong = r.is_finite() && i != j && r.abs() >= 0.95;
        let fg = if r.is_finite() && r.abs() > 0.6 {
            WHITE
        } else {
            TEXT
        };
        let size = if cell >= 50 {
            TICK_SIZE + 1.0
        } else {
            TICK_SIZE - 1.0
        };
        let font = (FONT, size).into_font();
        let font = if strong {
            font.style(FontStyle::Bold)
        } else {
            font
        };
        let style = TextStyle::from(font)
            .color(&fg)
            .pos(Pos::new(HPos::Center, VPos::Center));
        root.draw_text(&txt, &style, (cx + cell / 2, cy + cell / 2))
            .map_err(draw_err)
    }

    /// White lines between the cells and a frame around them.
    fn draw_lines(&self, root: &Area, n: usize) -> Result<(), ReportError> {
        let (x0, y0, cell, grid) = (self.x0, self.y0, self.cell, self.grid);
        for k in 0..=n as i32 {
            let grey = RGBColor(255, 255, 255).stroke_width(1);
            root.draw(&PathElement::new(
                vec![(x0, y0 + k * cell), (x0 + grid, y0 + k * cell)],
                grey,
            ))
            .map_err(draw_err)?;
            root.draw(&PathElement::new(
                vec![(x0 + k * cell, y0), (x0 + k * cell, y0 + grid)],
                grey,
            ))
            .map_err(draw_err)?;
        }
        root.draw(&Rectangle::new(
            [(x0, y0), (x0 + grid, y0 + grid)],
            RGBColor(90, 90, 90).stroke_width(1),
        ))
        .map_err(draw_err)
    }

    fn draw_column_labels(&self, root: &Area, names: &[String]) -> Result<(), ReportError> {
        let (x0, y0, cell, grid) = (self.x0, self.y0, self.cell, self.grid);
        for (j, name) in names.iter().enumerate() {
            let xc = x0 + j as i32 * cell + cell / 2;
            if self.col_labels_rotated {
                let style = TextStyle::from((FONT, TICK_SIZE + 1.0).into_font())
                    .color(&TEXT)
                    .transform(FontTransform::Rotate270)
                    .pos(Pos::new(HPos::Right, VPos::Center));
                root.draw_text(
                    &fit_text(name, self.label_w - 14, TICK_SIZE + 1.0),
                    &style,
                    (xc, y0 + grid + 8),
                )
                .map_err(draw_err)?;
            } else {
                let style = TextStyle::from((FONT, TICK_SIZE + 1.0).into_font())
                    .color(&TEXT)
                    .pos(Pos::new(HPos::Center, VPos::Top));
                root.draw_text(name, &style, (xc, y0 + grid + 8))
                    .map_err(draw_err)?;
            }
        }
        Ok(())
    }

    /// The colour bar right of the grid, with its ticks, label and the bold-face note.
    fn draw_colour_bar(&self, root: &Area) -> Result<(), ReportError> {
        let y0 = self.y0;
        let bx = self.x0 + self.grid + 40;
        let bh = self.grid.clamp(160, 360);
        let steps = 40;
        for s in 0..steps {
            let r = 1.0 - 2.0 * (s as f64 + 0.5) / steps as f64;
            let ya = y0 + s * bh / steps;
            let yb = y0 + (s + 1) * bh / steps;
            root.draw(&Rectangle::new(
                [(bx, ya), (bx + 22, yb)],
                corr_color(r).filled(),
            ))
            .map_err(draw_err)?;
        }
        root.draw(&Rectangle::new(
            [(bx, y0), (bx + 22, y0 + bh)],
            RGBColor(90, 90, 90).stroke_width(1),
        ))
        .map_err(draw_err)?;
        let tick_font = TextStyle::from((FONT, TICK_SIZE).into_font())
            .color(&TEXT)
            .pos(Pos::new(HPos::Left, VPos::Center));
        for (v, label) in [
            (1.0, "+1"),
            (0.5, "0.5"),
            (0.0, "0"),
            (-0.5, "-0.5"),
            (-1.0, "-1"),
        ] {
            let y = y0 + ((1.0 - v) / 2.0 * bh as f64).round() as i32;
            root.draw(&PathElement::new(
                vec![(bx + 22, y), (bx + 27, y)],
                BLACK.stroke_width(1),
            ))
            .map_err(draw_err)?;
            root.draw_text(label, &tick_font, (bx + 31, y))
                .map_err(draw_err)?;
        }
        let desc = TextStyle::from((FONT, DESC_SIZE).into_font())
            .color(&TEXT)
            .transform(FontTransform::Rotate270)
            .pos(Pos::new(HPos::Center, VPos::Center));
        root.draw_text("correlation [-]", &desc, (bx + 88, y0 + bh / 2))
            .map_err(draw_err)?;
        let note = TextStyle::from((FONT, LEGEND_SIZE - 1.0).into_font())
            .color(&MUTED)
            .pos(Pos::new(HPos::Left, VPos::Top));
        root.draw_text("bold: |r| ≥ 0.95", &note, (bx - 10, y0 + bh + 14))
            .map_err(draw_err)
    }
}
