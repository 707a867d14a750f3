//! PNG line plots of learning curves (plotters, text drawn with a system TrueType font).

use anyhow::{anyhow, bail};
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// One line of a panel.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// Index into the palette: the same learner keeps its colour across panels.
    pub color: usize,
    /// Drawn thin (a secondary view of a learner that also has a bold line).
    pub thin: bool,
    /// A shaded interval around the line: (low, high) at each of `points`' x. A line with
    /// a band joins a few measured points (a sweep's strengths), so each point is marked,
    /// with a shape per learner, which tells lines of alike colours apart.
    pub band: Option<Vec<(f64, f64)>>,
}

/// One chart of a figure.
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

/// Where Debian's fonts-dejavu-core puts its sans font; `DECONFOUND_FONT` overrides.
const FONT_CANDIDATES: [&str; 2] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

fn font_path() -> Option<PathBuf> {
    std::env::var_os("DECONFOUND_FONT")
        .map(PathBuf::from)
        .into_iter()
        .chain(FONT_CANDIDATES.iter().map(PathBuf::from))
        .find(|p| p.is_file())
}

/// Registers the labels' font once; fails with the install command when there is none.
pub fn ensure_font() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let path = font_path().ok_or_else(|| {
                "no TrueType font for the plots' labels; install one with `apt-get install fonts-dejavu-core` \
                 or point DECONFOUND_FONT at a .ttf file"
                    .to_string()
            })?;
            let bytes = std::fs::read(&path).map_err(|e| format!("cannot read the font {}: {e}", path.display()))?;
            // plotters keeps fonts for the whole process.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                .map_err(|_| format!("{} is not a usable TrueType font", path.display()))
        })
        .clone()
        .map_err(|e| anyhow!(e))
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad, hi + pad)
}

/// The RGB of palette slot `slot` (the colours of the figures, for the recordings too).
pub fn rgb(slot: usize) -> [u8; 3] {
    let (r, g, b) = Palette99::pick(slot).rgb();
    [r, g, b]
}

/// Draws `panels` side by side into a PNG at `path` (written to a temporary file first).
pub fn write_png(path: &Path, title: &str, panels: &[Panel]) -> anyhow::Result<()> {
    ensure_font()?;
    if panels.is_empty() {
        bail!("nothing to plot");
    }
    // plotters picks the format by the extension: the temporary file keeps `.png`.
    Ok(agents::records::checkpoint::write_via(path, Some("png"), |tmp| {
        draw(tmp, title, panels)
    })?)
}

fn draw(path: &Path, title: &str, panels: &[Panel]) -> Result<(), Box<dyn std::error::Error>> {
    let width = 640 * panels.len() as u32;
    let root = BitMapBackend::new(path, (width, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    let areas = root.split_evenly((1, panels.len()));
    for (panel, area) in panels.iter().zip(&areas) {
        let all = || panel.series.iter().flat_map(|s| s.points.iter());
        let band_ends = || {
            panel
                .series
                .iter()
                .flat_map(|s| s.band.iter().flatten())
                .flat_map(|&(lo, hi)| [lo, hi])
        };
        let (x0, x1) = range(all().map(|p| p.0));
        let (y0, y1) = range(all().map(|p| p.1).chain(band_ends()));
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(panel.x_label.as_str())
            .y_desc(panel.y_label.as_str())
            .label_style(("sans-serif", 13))
            .draw()?;
        for s in &panel.series {
            if let Some(band) = &s.band {
                let upper = s.points.iter().zip(band).map(|(p, b)| (p.0, b.1));
                let lower = s.points.iter().zip(band).rev().map(|(p, b)| (p.0, b.0));
                let fill = Palette99::pick(s.color).mix(0.18).filled();
                chart.draw_series(std::iter::once(Polygon::new(
                    upper.chain(lower).collect::<Vec<_>>(),
                    fill,
                )))?;
            }
            let style = Palette99::pick(s.color)
                .to_rgba()
                .stroke_width(if s.thin { 1 } else { 3 });
            let line = chart
                .draw_series(LineSeries::new(s.points.iter().copied(), style))?
                .label(s.name.as_str());
            if s.band.is_none() {
                line.legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
                continue;
            }
            let shape = s.color % 4;
            line.legend(move |(x, y)| {
                EmptyElement::at((x + 9, y)) + PathElement::new(vec![(-9, 0), (9, 0)], style) + marker(shape, style)
            });
            chart.draw_series(s.points.iter().map(|&p| EmptyElement::at(p) + marker(shape, style)))?;
        }
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 13))
            // See-through, so that no curve hides behind the legend.
            .background_style(WHITE.mix(0.45))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

/// A point's marker of `shape` (0–3: circle, triangle, square, cross), centred on it.
fn marker<DB: DrawingBackend>(shape: usize, style: ShapeStyle) -> DynElement<'static, DB, (i32, i32)> {
    const R: i32 = 5;
    let filled = style.filled();
    match shape {
        0 => Circle::new((0, 0), R, filled).into_dyn(),
        1 => TriangleMarker::new((0, 0), R + 1, filled).into_dyn(),
        2 => Rectangle::new([(-R + 1, -R + 1), (R - 1, R - 1)], filled).into_dyn(),
        _ => Cross::new((0, 0), R, style.stroke_width(2)).into_dyn(),
    }
}
