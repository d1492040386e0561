//! Pictures of maps: the hill-shaded scenario with its demonstrations and the
//! cost map with its colour bar. North is up (row 0 at the bottom); every
//! picture carries a scale bar and a legend.

mod canvas;

use std::path::Path;

use canvas::{BLACK, WHITE, shade};
pub use canvas::{Canvas, PngError, Rgb, ramp};

use crate::terrain::{Cell, Grid, GridGeometry};

/// Terrain tint, low to high.
const TERRAIN: [Rgb; 5] = [
    [46, 110, 62],
    [120, 160, 80],
    [210, 200, 130],
    [170, 120, 80],
    [240, 240, 240],
];
/// Perceptually ordered cost colours (close to viridis), cheap to dear.
const COST: [Rgb; 6] = [
    [68, 1, 84],
    [59, 82, 139],
    [33, 145, 140],
    [94, 201, 98],
    [190, 223, 38],
    [253, 231, 37],
];
const LETHAL: Rgb = [200, 20, 30];
const UNKNOWN: Rgb = [150, 150, 150];
const DEMO_COLOURS: [Rgb; 4] = [[20, 60, 200], [0, 150, 220], [120, 40, 180], [0, 90, 140]];
const START: Rgb = [0, 170, 60];
const GOAL: Rgb = [230, 110, 0];

/// Pixels per cell and the frame around the map.
struct Layout {
    px_per_cell: f64,
    margin: i64,
    map_w: i64,
    map_h: i64,
    legend_w: i64,
}

impl Layout {
    fn new(geometry: &GridGeometry, legend_w: i64) -> Self {
        let longest = geometry.rows().max(geometry.cols()) as f64;
        let px_per_cell = (600.0 / longest).clamp(1.0, 8.0);
        Self {
            px_per_cell,
            margin: 40,
            map_w: (geometry.cols() as f64 * px_per_cell).round() as i64,
            map_h: (geometry.rows() as f64 * px_per_cell).round() as i64,
            legend_w,
        }
    }

    fn canvas(&self) -> Canvas {
        Canvas::new(
            (2 * self.margin + self.map_w + self.legend_w) as usize,
            (2 * self.margin + self.map_h.max(420) + 30) as usize,
            WHITE,
        )
    }

    /// Pixel of a world point; north up.
    fn to_px(&self, g: &GridGeometry, x: f64, y: f64) -> [f64; 2] {
        let [x0, y0] = g.origin_m();
        let s = self.px_per_cell / g.resolution_m();
        [
            self.margin as f64 + (x - x0) * s,
            self.margin as f64 + self.map_h as f64 - (y - y0) * s,
        ]
    }

    /// Paint every cell with `colour(cell)`.
    fn paint_cells(&self, canvas: &mut Canvas, g: &GridGeometry, colour: impl Fn(Cell) -> Rgb) {
        for py in 0..self.map_h {
            for px in 0..self.map_w {
                let col = ((px as f64 + 0.5) / self.px_per_cell) as usize;
                let row_from_top = ((py as f64 + 0.5) / self.px_per_cell) as usize;
                let row = g.rows() - 1 - row_from_top.min(g.rows() - 1);
                canvas.put(
                    self.margin + px,
                    self.margin + py,
                    colour(Cell::new(row, col.min(g.cols() - 1))),
                );
            }
        }
        canvas.stroke_rect(
            self.margin - 1,
            self.margin - 1,
            self.map_w + 2,
            self.map_h + 2,
            BLACK,
        );
    }

    /// Scale bar below the map and a north arrow at the top of the legend column.
    fn scale_and_north(&self, canvas: &mut Canvas, g: &GridGeometry) {
        let width_m = g.size_m()[0];
        let bar_m = [0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0]
            .into_iter()
            .rev()
            .find(|&m| m <= width_m / 3.0)
            .unwrap_or(width_m / 3.0);
        let bar_px = (bar_m / g.resolution_m() * self.px_per_cell).round() as i64;
        let (x, y) = (self.margin, self.margin + self.map_h + 14);
        canvas.fill_rect(x, y, bar_px, 5, BLACK);
        canvas.fill_rect(x, y - 4, 2, 13, BLACK);
        canvas.fill_rect(x + bar_px - 2, y - 4, 2, 13, BLACK);
        let label = if bar_m >= 1.0 {
            format!("{bar_m:.0} m")
        } else {
            format!("{bar_m} m")
        };
        canvas.text(x + bar_px + 8, y - 2, &label, 1, BLACK);
        // North arrow, outside the map so it never hides a cell.
        let (lx, ly) = self.legend_origin();
        let (nx, ny) = (lx as f64 + 10.0, ly as f64 - 44.0);
        canvas.line([nx, ny + 22.0], [nx, ny], 3.0, BLACK);
        canvas.line([nx - 6.0, ny + 7.0], [nx, ny], 3.0, BLACK);
        canvas.line([nx + 6.0, ny + 7.0], [nx, ny], 3.0, BLACK);
        canvas.text(nx as i64 - 3, ny as i64 + 23, "N", 1, BLACK);
    }

    /// Top-left of the legend column, right of the map, below the north arrow.
    fn legend_origin(&self) -> (i64, i64) {
        (2 * self.margin + self.map_w - 16, self.margin + 48)
    }
}

/// Light intensity of each cell from a sun in the north-west, 45° up; NaN cells 0.
pub fn hillshade(dem: &Grid<f64>) -> Grid<f64> {
    let g = *dem.geometry();
    let res = g.resolution_m();
    let (az, alt) = (315f64.to_radians(), 45f64.to_radians());
    let sun = [alt.cos() * az.sin(), alt.cos() * az.cos(), alt.sin()];
    let z = |r: isize, c: isize| -> f64 {
        let r = r.clamp(0, g.rows() as isize - 1) as usize;
        let c = c.clamp(0, g.cols() as isize - 1) as usize;
        dem[Cell::new(r, c)]
    };
    Grid::from_vec(
        g,
        (0..g.len())
            .map(|i| {
                let Cell { row, col } = g.cell_at(i);
                let (r, c) = (row as isize, col as isize);
                let centre = z(r, c);
                let pick = |v: f64| if v.is_nan() { centre } else { v };
                let dzdx = (pick(z(r, c + 1)) - pick(z(r, c - 1))) / (2.0 * res);
                let dzdy = (pick(z(r + 1, c)) - pick(z(r - 1, c))) / (2.0 * res);
                let n = [-dzdx, -dzdy, 1.0];
                let norm = (n[0] * n[0] + n[1] * n[1] + 1.0).sqrt();
                let lit = (n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2]) / norm;
                if centre.is_nan() { 0.0 } else { lit.max(0.0) }
            })
            .collect(),
    )
    .expect("same geometry")
}

/// A disc region drawn on the scenario picture.
pub struct RegionMark {
    pub center_m: [f64; 2],
    pub radius_m: f64,
}

/// The scenario picture: hill-shaded DEM tinted by height, demonstrations
/// (or any drives, `lines_label` in the legend), start and goal regions if
/// given, scale bar, north arrow, legend. Also the picture of a built map.
pub fn scenario_png(
    path: &Path,
    title: &str,
    dem: &Grid<f64>,
    demos: &[Vec<[f64; 2]>],
    lines_label: &str,
    regions: Option<(&RegionMark, &RegionMark)>,
) -> Result<(), PngError> {
    let g = *dem.geometry();
    let layout = Layout::new(&g, 190);
    let mut canvas = layout.canvas();
    let shadeg = hillshade(dem);
    let known = dem.data().iter().filter(|v| !v.is_nan());
    let (lo, hi) = known.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
        (l.min(v), h.max(v))
    });
    let span = if hi > lo { hi - lo } else { 1.0 };
    layout.paint_cells(&mut canvas, &g, |c| {
        let z = dem[c];
        if z.is_nan() {
            UNKNOWN
        } else {
            shade(ramp(&TERRAIN, (z - lo) / span), 0.35 + 0.75 * shadeg[c])
        }
    });
    for (i, demo) in demos.iter().enumerate() {
        let colour = DEMO_COLOURS[i % DEMO_COLOURS.len()];
        for w in demo.windows(2) {
            canvas.line(
                layout.to_px(&g, w[0][0], w[0][1]),
                layout.to_px(&g, w[1][0], w[1][1]),
                2.0,
                colour,
            );
        }
    }
    let px_per_m = layout.px_per_cell / g.resolution_m();
    if let Some((start, goal)) = regions {
        for (region, colour) in [(start, START), (goal, GOAL)] {
            let c = layout.to_px(&g, region.center_m[0], region.center_m[1]);
            canvas.circle(c, region.radius_m * px_per_m, 3.0, colour);
        }
    }
    layout.scale_and_north(&mut canvas, &g);
    canvas.text(layout.margin, 12, title, 2, BLACK);

    let (lx, mut ly) = layout.legend_origin();
    canvas.text(lx, ly, "Legend", 1, BLACK);
    ly += 18;
    canvas.line(
        [lx as f64, ly as f64 + 4.0],
        [lx as f64 + 24.0, ly as f64 + 4.0],
        2.0,
        DEMO_COLOURS[0],
    );
    canvas.text(
        lx + 32,
        ly,
        &format!("{lines_label} ({})", demos.len()),
        1,
        BLACK,
    );
    ly += 18;
    if regions.is_some() {
        canvas.circle([lx as f64 + 12.0, ly as f64 + 4.0], 6.0, 3.0, START);
        canvas.text(lx + 32, ly, "start region", 1, BLACK);
        ly += 18;
        canvas.circle([lx as f64 + 12.0, ly as f64 + 4.0], 6.0, 3.0, GOAL);
        canvas.text(lx + 32, ly, "goal region", 1, BLACK);
        ly += 18;
    }
    canvas.fill_rect(lx + 6, ly, 12, 10, UNKNOWN);
    canvas.text(lx + 32, ly, "unknown", 1, BLACK);
    ly += 26;
    canvas.text(lx, ly, "elevation (m)", 1, BLACK);
    ly += 14;
    colour_bar(&mut canvas, lx, ly, &TERRAIN, lo, hi, "");
    canvas.write_png(path)
}

/// A vertical colour bar with ticks at the bottom, middle and top.
fn colour_bar(canvas: &mut Canvas, x: i64, y: i64, stops: &[Rgb], lo: f64, hi: f64, suffix: &str) {
    let h = 160;
    for i in 0..h {
        let t = 1.0 - i as f64 / (h - 1) as f64;
        canvas.fill_rect(x, y + i, 20, 1, ramp(stops, t));
    }
    canvas.stroke_rect(x - 1, y - 1, 22, h + 2, BLACK);
    for (k, t) in [(0, 1.0), (1, 0.5), (2, 0.0)] {
        let ty = y + k * (h - 1) / 2;
        canvas.fill_rect(x + 20, ty, 5, 1, BLACK);
        canvas.text(
            x + 30,
            ty - 3,
            &format!("{:.2}{suffix}", lo + t * (hi - lo)),
            1,
            BLACK,
        );
    }
}

/// The cost-map picture: cost colour map with colour bar, lethal and unknown
/// cells in their own colours, scale bar, north arrow.
pub fn costmap_png(
    path: &Path,
    title: &str,
    cost: &Grid<f64>,
    unknown: &Grid<bool>,
    c_max: f64,
) -> Result<(), PngError> {
    let (canvas, ..) = costmap_canvas(title, cost, unknown, c_max);
    canvas.write_png(path)
}

/// The cost-map picture as a canvas, its layout and the legend's next free row.
fn costmap_canvas(
    title: &str,
    cost: &Grid<f64>,
    unknown: &Grid<bool>,
    c_max: f64,
) -> (Canvas, Layout, i64) {
    let g = *cost.geometry();
    let layout = Layout::new(&g, 170);
    let mut canvas = layout.canvas();
    layout.paint_cells(&mut canvas, &g, |c| {
        let v = cost[c];
        if unknown[c] {
            UNKNOWN
        } else if v.is_infinite() {
            LETHAL
        } else {
            ramp(&COST, v / c_max)
        }
    });
    layout.scale_and_north(&mut canvas, &g);
    canvas.text(layout.margin, 12, title, 2, BLACK);
    let (lx, mut ly) = layout.legend_origin();
    canvas.text(lx, ly, "cost", 1, BLACK);
    ly += 14;
    colour_bar(&mut canvas, lx, ly, &COST, 0.0, c_max, "");
    ly += 180;
    canvas.fill_rect(lx, ly, 20, 12, LETHAL);
    canvas.text(lx + 30, ly + 2, "lethal", 1, BLACK);
    ly += 20;
    canvas.fill_rect(lx, ly, 20, 12, UNKNOWN);
    canvas.text(lx + 30, ly + 2, "unknown", 1, BLACK);
    (canvas, layout, ly + 26)
}

/// A path drawn on the plan picture: (x, y, driving direction) points.
pub struct PathMark<'a> {
    pub label: &'a str,
    pub points: &'a [([f64; 2], i8)],
    pub colour: Rgb,
}

/// Colours of the paths of the plan picture, in order.
pub const PATH_COLOURS: [Rgb; 2] = [[255, 255, 255], [255, 60, 200]];

#[allow(clippy::too_many_arguments)]
/// The plan picture: the cost map, the paths (reverse driving dashed), the
/// start (green) and goal (orange) poses with their headings, legend.
pub fn plan_png(
    path: &Path,
    title: &str,
    cost: &Grid<f64>,
    unknown: &Grid<bool>,
    c_max: f64,
    paths: &[PathMark<'_>],
    start: [f64; 3],
    goal: [f64; 3],
) -> Result<(), PngError> {
    let g = *cost.geometry();
    let (mut canvas, layout, mut ly) = costmap_canvas(title, cost, unknown, c_max);
    for mark in paths {
        for (k, w) in mark.points.windows(2).enumerate() {
            // Reverse driving: every other piece left out, a dashed line.
            if w[1].1 < 0 && k % 2 == 1 {
                continue;
            }
            let (a, b) = (w[0].0, w[1].0);
            canvas.line(
                layout.to_px(&g, a[0], a[1]),
                layout.to_px(&g, b[0], b[1]),
                2.5,
                mark.colour,
            );
        }
    }
    let px_per_m = layout.px_per_cell / g.resolution_m();
    for (pose, colour) in [(start, START), (goal, GOAL)] {
        let c = layout.to_px(&g, pose[0], pose[1]);
        canvas.disc(c, 6.0, colour);
        let tip = [
            c[0] + 0.8 * px_per_m * pose[2].cos(),
            c[1] - 0.8 * px_per_m * pose[2].sin(),
        ];
        canvas.line(c, tip, 3.0, colour);
    }
    let lx = layout.legend_origin().0;
    // Marks without a label are drawn but not listed (a route's replans).
    for mark in paths.iter().filter(|m| !m.label.is_empty()) {
        canvas.line(
            [lx as f64, ly as f64 + 4.0],
            [lx as f64 + 20.0, ly as f64 + 4.0],
            2.5,
            BLACK,
        );
        canvas.line(
            [lx as f64 + 1.0, ly as f64 + 4.0],
            [lx as f64 + 19.0, ly as f64 + 4.0],
            1.5,
            mark.colour,
        );
        canvas.text(lx + 30, ly, mark.label, 1, BLACK);
        ly += 18;
    }
    for (label, colour) in [("start", START), ("goal", GOAL)] {
        canvas.disc([lx as f64 + 10.0, ly as f64 + 4.0], 5.0, colour);
        canvas.text(lx + 30, ly, label, 1, BLACK);
        ly += 18;
    }
    canvas.text(lx, ly, "dashed: reverse", 1, BLACK);
    canvas.write_png(path)
}

/// One line of a plot.
pub struct Series<'a> {
    pub label: &'a str,
    pub colour: Rgb,
    /// (x, y) points; non-finite y values break the line.
    pub points: Vec<[f64; 2]>,
}

/// One panel of a figure: axes with ticks, lines, an optional dashed
/// horizontal line, and a legend when there is more than one line.
pub struct Panel<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub series: Vec<Series<'a>>,
    pub threshold: Option<f64>,
    /// Round the y range out to whole numbers (log scales).
    pub integer_y: bool,
}

/// Colours of the evaluation's methods, in `eval::Method::ALL` order.
pub const METHOD_COLOURS: [Rgb; 3] = [[20, 60, 200], [230, 110, 0], [0, 150, 60]];

fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.min(v), h.max(v))
        });
    lo.is_finite().then_some((lo, hi))
}

fn draw_panel(canvas: &mut Canvas, x0: i64, y0: i64, w: i64, h: i64, panel: &Panel<'_>) {
    let (left, right, top, bottom) = (80i64, 20i64, 50i64, 50i64);
    let ys = panel
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p[1]));
    let (mut lo, mut hi) = range(ys.chain(panel.threshold)).unwrap_or((0.0, 1.0));
    if hi - lo < 1e-9 {
        (lo, hi) = (lo - 0.5, hi + 0.5);
    }
    if panel.integer_y {
        (lo, hi) = (lo.floor(), hi.ceil());
    } else {
        let pad = 0.05 * (hi - lo);
        (lo, hi) = (lo - pad, hi + pad);
    }
    let xs = panel
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p[0]));
    let (mut x_lo, mut x_hi) = range(xs).unwrap_or((0.0, 1.0));
    if x_hi - x_lo < 1e-9 {
        (x_lo, x_hi) = (x_lo - 0.5, x_hi + 0.5);
    }
    let (pw, ph) = ((w - left - right) as f64, (h - top - bottom) as f64);
    let to_px = |x: f64, y: f64| -> [f64; 2] {
        [
            (x0 + left) as f64 + pw * (x - x_lo) / (x_hi - x_lo),
            (y0 + top) as f64 + ph * (1.0 - (y - lo) / (hi - lo)),
        ]
    };
    canvas.stroke_rect(
        x0 + left,
        y0 + top,
        w - left - right,
        h - top - bottom,
        BLACK,
    );
    let number = |v: f64| {
        if (v - v.round()).abs() < 1e-9 && v.abs() < 1e6 {
            format!("{v:.0}")
        } else if v.abs() >= 10.0 {
            format!("{v:.1}")
        } else {
            format!("{v:.3}")
        }
    };
    for k in 0..=4 {
        let v = lo + (hi - lo) * k as f64 / 4.0;
        let [_, y] = to_px(x_lo, v);
        canvas.fill_rect(x0 + left - 5, y as i64, 5, 1, BLACK);
        canvas.text(x0 + 8, y as i64 - 3, &number(v), 1, BLACK);
        let xv = x_lo + (x_hi - x_lo) * k as f64 / 4.0;
        let [x, _] = to_px(xv, lo);
        canvas.fill_rect(x as i64, y0 + h - bottom, 1, 5, BLACK);
        canvas.text(x as i64 - 8, y0 + h - bottom + 10, &number(xv), 1, BLACK);
    }
    if let Some(t) = panel.threshold {
        let [_, y] = to_px(x_lo, t);
        for x in (x0 + left..x0 + w - right).step_by(8) {
            canvas.fill_rect(x, y as i64, 4, 1, [200, 20, 30]);
        }
    }
    for s in &panel.series {
        for pair in s.points.windows(2) {
            if pair[0][1].is_finite() && pair[1][1].is_finite() {
                canvas.line(
                    to_px(pair[0][0], pair[0][1]),
                    to_px(pair[1][0], pair[1][1]),
                    2.0,
                    s.colour,
                );
            }
        }
        if s.points.len() <= 40 {
            for p in s.points.iter().filter(|p| p[1].is_finite()) {
                canvas.disc(to_px(p[0], p[1]), 3.5, s.colour);
            }
        }
    }
    canvas.text(x0 + left, y0 + 12, panel.title, 2, BLACK);
    canvas.text(
        x0 + left + (w - left - right) / 2 - 40,
        y0 + h - 18,
        panel.x_label,
        1,
        BLACK,
    );
    canvas.text(x0 + 8, y0 + top - 14, panel.y_label, 1, BLACK);
    if panel.series.len() > 1 {
        let (lx, mut ly) = (x0 + w - right - 110, y0 + top + 10);
        for s in &panel.series {
            canvas.line(
                [lx as f64, ly as f64 + 4.0],
                [lx as f64 + 20.0, ly as f64 + 4.0],
                2.0,
                s.colour,
            );
            canvas.text(lx + 28, ly, s.label, 1, BLACK);
            ly += 16;
        }
    }
}

/// Panels side by side, each 720 × 460 pixels, into one PNG.
pub fn figure_png(path: &Path, panels: &[Panel<'_>]) -> Result<(), PngError> {
    let (w, h) = (720i64, 460i64);
    let mut canvas = Canvas::new(w as usize * panels.len().max(1), h as usize, WHITE);
    for (k, panel) in panels.iter().enumerate() {
        draw_panel(&mut canvas, k as i64 * w, 0, w, h, panel);
    }
    canvas.write_png(path)
}

/// A line plot of `values` against their index from 1 (the convergence
/// curve of training: log10 max |Δθ| per iteration), with a dashed line at
/// `threshold`.
pub fn line_plot_png(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    values: &[f64],
    threshold: Option<f64>,
) -> Result<(), PngError> {
    let series = Series {
        label: "",
        colour: METHOD_COLOURS[0],
        points: values
            .iter()
            .enumerate()
            .map(|(i, &v)| [(i + 1) as f64, v])
            .collect(),
    };
    figure_png(
        path,
        &[Panel {
            title,
            x_label,
            y_label,
            series: vec![series],
            threshold,
            integer_y: true,
        }],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn north_is_up_and_lethal_unknown_are_distinct() {
        // A 4 × 4 grid: row 3 (north) lethal, cell (0, 0) unknown.
        let g = GridGeometry::new(4, 4, 1.0, [0.0, 0.0]).unwrap();
        let mut cost = Grid::filled(g, 0.5);
        for c in 0..4 {
            cost[Cell::new(3, c)] = f64::INFINITY;
        }
        let mut unknown = Grid::filled(g, false);
        unknown[Cell::new(0, 0)] = true;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        costmap_png(&path, "t", &cost, &unknown, 1.0).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        let layout = Layout::new(&g, 170);
        let at = |x: f64, y: f64| {
            let [px, py] = layout.to_px(&g, x, y);
            let i = (py as usize * info.width as usize + px as usize) * 3;
            [buf[i], buf[i + 1], buf[i + 2]]
        };
        assert_eq!(at(2.5, 3.5), LETHAL, "north row at the top");
        assert_eq!(at(0.5, 0.5), UNKNOWN, "south-west cell at the bottom left");
        assert_eq!(at(2.5, 1.5), ramp(&COST, 0.5));
    }
}
