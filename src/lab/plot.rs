//! The bench's log-log plots of trace time and of memory against error, drawn with `plotters`
//! into a bitmap.
//!
//! Text is drawn with the public-domain 8x8 bitmap font of `font8x8` through a thin wrapper
//! around plotters' bitmap backend, so no system font (fontconfig, FreeType) is needed.

use std::path::Path;

use plotters::prelude::*;
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind,
    text_anchor::{HPos, VPos},
};

use crate::error::{Error, Result};
use crate::lab::bench::{BenchReport, Method, Row, human_bytes};

/// plotters' bitmap backend with text from an 8x8 bitmap font.
struct Bitmap8<'a> {
    inner: BitMapBackend<'a>,
}

type BackendError<'a> = <BitMapBackend<'a> as DrawingBackend>::ErrorType;

/// Integer magnification of the 8x8 glyphs for a font size in pixels.
fn scale(size: f64) -> i32 {
    ((size / 11.0).round() as i32).max(1)
}

impl<'a> DrawingBackend for Bitmap8<'a> {
    type ErrorType = BackendError<'a>;

    fn get_size(&self) -> (u32, u32) {
        self.inner.get_size()
    }

    fn ensure_prepared(&mut self) -> std::result::Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.ensure_prepared()
    }

    fn present(&mut self) -> std::result::Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.present()
    }

    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> std::result::Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_pixel(point, color)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> std::result::Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_line(from, to, style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> std::result::Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_rect(upper_left, bottom_right, style, fill)
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> std::result::Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_path(path, style)
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> std::result::Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_circle(center, radius, style, fill)
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> std::result::Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.fill_polygon(vert, style)
    }

    fn estimate_text_size<TStyle: BackendTextStyle>(
        &self,
        text: &str,
        style: &TStyle,
    ) -> std::result::Result<(u32, u32), DrawingErrorKind<Self::ErrorType>> {
        let s = scale(style.size()) as u32;
        Ok((8 * s * text.chars().count() as u32, 8 * s))
    }

    fn draw_text<TStyle: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &TStyle,
        pos: BackendCoord,
    ) -> std::result::Result<(), DrawingErrorKind<Self::ErrorType>> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let s = scale(style.size());
        let (w, h) = (8 * s * text.chars().count() as i32, 8 * s);
        let dx = match style.anchor().h_pos {
            HPos::Left => 0,
            HPos::Right => -w,
            HPos::Center => -w / 2,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0,
            VPos::Center => -h / 2,
            VPos::Bottom => -h,
        };
        let trans = style.transform();
        let (width, height) = self.get_size();
        for (k, ch) in text.chars().enumerate() {
            let code = ch as usize;
            let glyph = font8x8::legacy::BASIC_LEGACY
                .get(code)
                .copied()
                .unwrap_or(font8x8::legacy::BASIC_LEGACY[b'?' as usize]);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) == 0 {
                        continue;
                    }
                    for sy in 0..s {
                        for sx in 0..s {
                            let x = dx + (k as i32 * 8 + col) * s + sx;
                            let y = dy + row as i32 * s + sy;
                            let (x, y) = trans.transform(x, y);
                            let (x, y) = (pos.0 + x, pos.1 + y);
                            if x >= 0 && y >= 0 && x < width as i32 && y < height as i32 {
                                self.inner.draw_pixel((x, y), color)?;
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

fn plot_error(e: impl std::fmt::Display) -> Error {
    Error::InvalidArgument(format!("drawing the plot: {e}"))
}

/// Draws trace time (ms) against `rms_rel_t_err` on log-log axes, one line per method with
/// each point labelled by its N or L, into a `width x height` PNG at `path`. Rows with zero
/// error (the reference itself) cannot sit on a log axis and are left out.
pub fn time_vs_error(report: &BenchReport, path: &Path, width: u32, height: u32) -> Result<()> {
    let caption = format!(
        "{}: trace time vs error, {} {} rays",
        report.scene,
        report.rays,
        format!("{:?}", report.ray_kind).to_lowercase()
    );
    let label = |y: f64| {
        if y >= 10.0 {
            format!("{y:.0}")
        } else if y >= 1.0 {
            format!("{y:.1}")
        } else {
            format!("{y:.3}")
        }
    };
    against_error(
        report,
        path,
        (width, height),
        &caption,
        ("trace ms", &|r: &Row| r.trace_ms, &label),
    )
}

/// Draws memory (Embree's bytes plus ours, log scale) against `rms_rel_t_err`, as
/// [`time_vs_error`] draws time: what each method's error costs in memory.
pub fn memory_vs_error(report: &BenchReport, path: &Path, width: u32, height: u32) -> Result<()> {
    let caption = format!("{}: memory vs error", report.scene);
    against_error(
        report,
        path,
        (width, height),
        &caption,
        ("memory", &|r: &Row| r.memory_bytes as f64, &|y: f64| {
            human_bytes(y as i64)
        }),
    )
}

/// A figure of one row quantity (`y`: its name, value and tick labels) against error.
type Quantity<'a> = (&'a str, &'a dyn Fn(&Row) -> f64, &'a dyn Fn(f64) -> String);

fn against_error(
    report: &BenchReport,
    path: &Path,
    (width, height): (u32, u32),
    caption: &str,
    (y_name, y_of, y_label): Quantity,
) -> Result<()> {
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    {
        let root = Bitmap8 {
            inner: BitMapBackend::with_buffer(&mut buf, (width, height)),
        }
        .into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        let pts: Vec<(Method, u32, f64, f64)> = report
            .rows
            .iter()
            .filter(|r| r.rms_rel_t_err > 0.0 && y_of(r) > 0.0)
            .map(|r| (r.method, r.n, r.rms_rel_t_err, y_of(r)))
            .collect();
        if pts.is_empty() {
            return Err(Error::InvalidArgument(
                "nothing to plot: no row has a nonzero error".into(),
            ));
        }
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(_, _, x, y) in &pts {
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        let (x0, x1) = (x0 / 2.0, x1 * 2.0);
        let (y0, y1) = (y0 / 2.0, y1 * 2.0);
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, ("sans-serif", 22))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(80)
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc(format!(
                "RMS |t - t_ref| / scene diagonal (ref: subdiv L={})",
                report.oracle_rate
            ))
            .y_desc(y_name)
            .x_label_formatter(&|x| format!("{x:.0e}"))
            .y_label_formatter(&|&y| y_label(y))
            .label_style(("sans-serif", 11))
            .axis_desc_style(("sans-serif", 11))
            .draw()
            .map_err(plot_error)?;
        let colours = [
            (Method::Walk, RGBColor(200, 30, 30)),
            (Method::WalkCompact, RGBColor(150, 20, 90)),
            (Method::WalkFlat, RGBColor(230, 150, 30)),
            (Method::Pretess, RGBColor(30, 90, 200)),
            (Method::PretessRobust, RGBColor(120, 60, 180)),
            (Method::Grid, RGBColor(20, 170, 190)),
            (Method::Subdiv, RGBColor(20, 150, 60)),
        ];
        for (method, colour) in colours {
            let series: Vec<(f64, f64)> = pts
                .iter()
                .filter(|p| p.0 == method)
                .map(|p| (p.2, p.3))
                .collect();
            if series.is_empty() {
                continue;
            }
            chart
                .draw_series(LineSeries::new(
                    series.clone(),
                    Color::stroke_width(&colour, 2),
                ))
                .map_err(plot_error)?
                .label(method.name())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], Color::stroke_width(&colour, 2))
                });
            chart
                .draw_series(series.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                .map_err(plot_error)?;
            chart
                .draw_series(pts.iter().filter(|p| p.0 == method).map(|p| {
                    Text::new(
                        format!("{}", p.1),
                        (p.2, p.3),
                        ("sans-serif", 11).into_font().color(&colour),
                    )
                }))
                .map_err(plot_error)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 11))
            .draw()
            .map_err(plot_error)?;
        root.present().map_err(plot_error)?;
    }
    image::save_buffer(path, &buf, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::InvalidArgument(format!("writing {}: {e}", path.display())))
}
