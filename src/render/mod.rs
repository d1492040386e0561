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

/// The colour of a cell's cost, for the pictures and for Foxglove's map
/// alike: unknown grey, lethal (+∞) red, otherwise the cost ramp from 0 to
/// `c_max` (violet to yellow).
pub fn cost_colour(cost: f64, unknown: bool, c_max: f64) -> Rgb {
    if unknown {
        UNKNOWN
    } else if cost.is_infinite() {
        LETHAL
    } else {
        ramp(&COST, cost / c_max)
    }
}
const DEMO_COLOURS: [Rgb; 4] = [[20, 60, 200], [0, 150, 220], [120, 40, 180], [0, 90, 140]];
const START: Rgb = [0, 170, 60];
const GOAL: Rgb = [230, 110, 0];

/// Pixels per cell and the frame around the map.
struct Layout {
    px_per_cell: f64,
    margin: i64,
    map_w: i64,
    map_h: i64,
    /// The area drawn: the map's own, or wider where a point to show lies
    /// beyond it (on the same lattice).
    view: GridGeometry,
    /// The canvas's width: the map and legend column, or wider where a
    /// title or a legend label needs it.
    width: i64,
}

impl Layout {
    fn new(view: &GridGeometry, legend_w: i64) -> Self {
        let longest = view.rows().max(view.cols()) as f64;
        let px_per_cell = (600.0 / longest).clamp(1.0, 8.0);
        let margin = 40;
        let map_w = (view.cols() as f64 * px_per_cell).round() as i64;
        Self {
            px_per_cell,
            margin,
            map_w,
            map_h: (view.rows() as f64 * px_per_cell).round() as i64,
            view: *view,
            width: 2 * margin + map_w + legend_w,
        }
    }

    /// Widen the canvas so that the title (at the top left, scale 2) and
    /// every legend label (at the legend's label column, scale 1) fit.
    fn fit_text<'a>(&mut self, title: &str, labels: impl IntoIterator<Item = &'a str>) {
        let title_end = self.margin + Canvas::text_width(title, TITLE_SCALE) + self.margin;
        let label_end = labels
            .into_iter()
            .map(|l| self.legend_origin().0 + LABEL_DX + Canvas::text_width(l, 1) + 8)
            .max()
            .unwrap_or(0);
        self.width = self.width.max(title_end).max(label_end);
    }

    fn canvas(&self) -> Canvas {
        Canvas::new(
            self.width as usize,
            (2 * self.margin + self.map_h.max(420) + 30) as usize,
            WHITE,
        )
    }

    /// The title, top left; returns its text box `[x, y, w, h]`.
    fn title(&self, canvas: &mut Canvas, title: &str) -> [i64; 4] {
        let w = canvas.text(self.margin, 12, title, TITLE_SCALE, BLACK);
        [self.margin, 12, w, 8 * TITLE_SCALE]
    }

    /// Pixel of a world point; north up.
    fn to_px(&self, x: f64, y: f64) -> [f64; 2] {
        let [x0, y0] = self.view.origin_m();
        let s = self.px_per_cell / self.view.resolution_m();
        [
            self.margin as f64 + (x - x0) * s,
            self.margin as f64 + self.map_h as f64 - (y - y0) * s,
        ]
    }

    /// The pixel of a world point, moved onto the drawn area's edge if it
    /// lies beyond (a goal far off the map is shown where it lies ahead).
    fn to_px_inside(&self, x: f64, y: f64) -> [f64; 2] {
        let [px, py] = self.to_px(x, y);
        let (m, w, h) = (self.margin as f64, self.map_w as f64, self.map_h as f64);
        let clamp = |v: f64, lo: f64, hi: f64| if v.is_nan() { lo } else { v.clamp(lo, hi) };
        [clamp(px, m, m + w), clamp(py, m, m + h)]
    }

    /// Paint every cell of the view with `colour(cell)`.
    fn paint_cells(&self, canvas: &mut Canvas, colour: impl Fn(Cell) -> Rgb) {
        let g = &self.view;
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
    fn scale_and_north(&self, canvas: &mut Canvas) {
        let g = &self.view;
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
        canvas.text(x + bar_px + 8, y - 2, &scale_label(bar_m), 1, BLACK);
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

/// Scale of the titles' font (8 × 8 pixels per character at scale 1).
const TITLE_SCALE: i64 = 2;
/// Legend labels start this far right of the legend column.
const LABEL_DX: i64 = 30;

/// The scale bar's label.
fn scale_label(bar_m: f64) -> String {
    if bar_m >= 1.0 {
        format!("{bar_m:.0} m")
    } else {
        format!("{bar_m} m")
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
    scenario_picture(title, dem, demos, lines_label, regions)
        .canvas
        .write_png(path)
}

/// A drawn picture and where its parts went (the tests look at them).
#[cfg_attr(not(test), allow(dead_code))]
struct Picture {
    canvas: Canvas,
    layout: Layout,
    /// The title's text box, `[x, y, w, h]`.
    title_box: [i64; 4],
    /// Each legend label's text box.
    label_boxes: Vec<[i64; 4]>,
    /// Each listed path's legend swatch, `[x, y, w, h]`.
    swatches: Vec<[i64; 4]>,
}

impl Picture {
    /// A picture with no path swatches (yet).
    fn new(
        canvas: Canvas,
        layout: Layout,
        title_box: [i64; 4],
        label_boxes: Vec<[i64; 4]>,
    ) -> Self {
        Self {
            canvas,
            layout,
            title_box,
            label_boxes,
            swatches: Vec::new(),
        }
    }
}

/// Legend rows: a swatch left, its label at `LABEL_DX`.
struct Legend<'a> {
    canvas: &'a mut Canvas,
    x: i64,
    y: i64,
    label_boxes: Vec<[i64; 4]>,
}

impl Legend<'_> {
    fn label(&mut self, dy: i64, text: &str) {
        let (x, y) = (self.x + LABEL_DX, self.y + dy);
        let w = self.canvas.text(x, y, text, 1, BLACK);
        self.label_boxes.push([x, y, w, 8]);
    }
}

fn scenario_picture(
    title: &str,
    dem: &Grid<f64>,
    demos: &[Vec<[f64; 2]>],
    lines_label: &str,
    regions: Option<(&RegionMark, &RegionMark)>,
) -> Picture {
    let g = *dem.geometry();
    let lines_text = format!("{lines_label} ({})", demos.len());
    let mut layout = Layout::new(&g, 190);
    layout.fit_text(
        title,
        [
            lines_text.as_str(),
            "start region",
            "goal region",
            "unknown",
            "elevation (m)",
        ],
    );
    let mut canvas = layout.canvas();
    let shadeg = hillshade(dem);
    let known = dem.data().iter().filter(|v| !v.is_nan());
    let (lo, hi) = known.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
        (l.min(v), h.max(v))
    });
    let span = if hi > lo { hi - lo } else { 1.0 };
    layout.paint_cells(&mut canvas, |c| {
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
                layout.to_px(w[0][0], w[0][1]),
                layout.to_px(w[1][0], w[1][1]),
                2.0,
                colour,
            );
        }
    }
    let px_per_m = layout.px_per_cell / g.resolution_m();
    if let Some((start, goal)) = regions {
        for (region, colour) in [(start, START), (goal, GOAL)] {
            let c = layout.to_px(region.center_m[0], region.center_m[1]);
            canvas.circle(c, region.radius_m * px_per_m, 3.0, colour);
        }
    }
    layout.scale_and_north(&mut canvas);
    let title_box = layout.title(&mut canvas, title);

    let (lx, ly) = layout.legend_origin();
    canvas.text(lx, ly, "Legend", 1, BLACK);
    let mut legend = Legend {
        canvas: &mut canvas,
        x: lx,
        y: ly + 18,
        label_boxes: Vec::new(),
    };
    let y = legend.y as f64;
    legend.canvas.line(
        [lx as f64, y + 4.0],
        [lx as f64 + 24.0, y + 4.0],
        2.0,
        DEMO_COLOURS[0],
    );
    legend.label(0, &lines_text);
    legend.y += 18;
    if regions.is_some() {
        for (label, colour) in [("start region", START), ("goal region", GOAL)] {
            let y = legend.y as f64;
            legend
                .canvas
                .circle([lx as f64 + 12.0, y + 4.0], 6.0, 3.0, colour);
            legend.label(0, label);
            legend.y += 18;
        }
    }
    legend.canvas.fill_rect(lx + 6, legend.y, 12, 10, UNKNOWN);
    legend.label(0, "unknown");
    legend.y += 26;
    let label_boxes = std::mem::take(&mut legend.label_boxes);
    let ly = legend.y;
    canvas.text(lx, ly, "elevation (m)", 1, BLACK);
    colour_bar(&mut canvas, lx, ly + 14, &TERRAIN, lo, hi, "");
    Picture::new(canvas, layout, title_box, label_boxes)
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
            x + LABEL_DX,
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
    costmap_picture(title, cost, unknown, c_max, &[], cost.geometry())
        .0
        .canvas
        .write_png(path)
}

/// Colour of the ground drawn beyond the map (where a point to show lies).
const OUTSIDE: Rgb = [225, 225, 225];

/// The cost-map picture over `view` (the map's geometry, or a wider area on
/// its lattice: cells beyond the map are drawn as outside it), with room in
/// the legend for `labels`; also returns the legend's next free row.
fn costmap_picture(
    title: &str,
    cost: &Grid<f64>,
    unknown: &Grid<bool>,
    c_max: f64,
    labels: &[&str],
    view: &GridGeometry,
) -> (Picture, i64) {
    let g = *cost.geometry();
    let mut layout = Layout::new(view, 170);
    let outside = view != &g;
    let fixed = ["lethal", "unknown", "outside the map", "10.00"];
    layout.fit_text(title, labels.iter().copied().chain(fixed));
    let mut canvas = layout.canvas();
    // The view's lattice is the map's, shifted by whole cells.
    let res = g.resolution_m();
    let shift = |a: f64, b: f64| ((a - b) / res).round() as isize;
    let (dc, dr) = (
        shift(g.origin_m()[0], view.origin_m()[0]),
        shift(g.origin_m()[1], view.origin_m()[1]),
    );
    layout.paint_cells(&mut canvas, |c| {
        let (row, col) = (c.row as isize - dr, c.col as isize - dc);
        if row < 0 || col < 0 || row >= g.rows() as isize || col >= g.cols() as isize {
            return OUTSIDE;
        }
        let c = Cell::new(row as usize, col as usize);
        cost_colour(cost[c], unknown[c], c_max)
    });
    if outside {
        // The map's own edge inside the wider view.
        let [x0, y1] = layout.to_px(g.origin_m()[0], g.origin_m()[1] + g.size_m()[1]);
        let s = layout.px_per_cell;
        canvas.stroke_rect(
            x0.round() as i64 - 1,
            y1.round() as i64 - 1,
            (g.cols() as f64 * s).round() as i64 + 2,
            (g.rows() as f64 * s).round() as i64 + 2,
            BLACK,
        );
    }
    layout.scale_and_north(&mut canvas);
    let title_box = layout.title(&mut canvas, title);
    let (lx, mut ly) = layout.legend_origin();
    canvas.text(lx, ly, "cost", 1, BLACK);
    ly += 14;
    colour_bar(&mut canvas, lx, ly, &COST, 0.0, c_max, "");
    ly += 180;
    let mut legend = Legend {
        canvas: &mut canvas,
        x: lx,
        y: ly,
        label_boxes: Vec::new(),
    };
    let mut swatch = |colour: Rgb, label: &str| {
        legend.canvas.fill_rect(lx, legend.y, 20, 12, colour);
        legend.label(2, label);
        legend.y += 20;
    };
    swatch(LETHAL, "lethal");
    swatch(UNKNOWN, "unknown");
    if outside {
        swatch(OUTSIDE, "outside the map");
    }
    let next = legend.y + 6;
    let label_boxes = std::mem::take(&mut legend.label_boxes);
    (Picture::new(canvas, layout, title_box, label_boxes), next)
}

/// A path drawn on the plan picture: (x, y, driving direction) points.
pub struct PathMark<'a> {
    pub label: &'a str,
    pub points: &'a [([f64; 2], i8)],
    pub colour: Rgb,
}

/// Colours of the paths of the plan picture, in order.
pub const PATH_COLOURS: [Rgb; 2] = [[255, 255, 255], [255, 60, 200]];

/// Width (px) of the lines of each listed path: the first listed widest, so
/// that a later path drawn over an earlier one (the driven over the
/// planned) leaves the earlier one showing on both sides.
fn path_widths(paths: &[PathMark<'_>]) -> Vec<f64> {
    let listed = paths.iter().filter(|m| !m.label.is_empty()).count().max(1);
    let mut layer = 0usize;
    paths
        .iter()
        .enumerate()
        .map(|(k, m)| {
            // An unlisted mark (a route's replans) is drawn as the listed one before it.
            if k > 0 && !m.label.is_empty() {
                layer = (layer + 1).min(listed - 1);
            }
            2.5 + 2.0 * (listed - 1 - layer) as f64
        })
        .collect()
}

/// The area the plan picture shows: the map, widened on its lattice to hold
/// with a margin every finite point of `points` that lies beyond it, but by
/// at most the map's own longest side on each side (a goal far beyond is
/// shown at the edge).
fn plan_view(g: &GridGeometry, points: impl Iterator<Item = [f64; 2]>) -> GridGeometry {
    let res = g.resolution_m();
    let [x0, y0] = g.origin_m();
    let [w, h] = g.size_m();
    let pad = 0.05 * w.max(h) + 2.0 * res;
    let (mut lo, mut hi) = ([x0, y0], [x0 + w, y0 + h]);
    let beyond = |p: &[f64; 2]| g.cell_of(p[0], p[1]).is_none();
    for p in points.filter(|p| p[0].is_finite() && p[1].is_finite() && beyond(p)) {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k] - pad);
            hi[k] = hi[k].max(p[k] + pad);
        }
    }
    let cap = g.rows().max(g.cols()) as f64;
    let cells = |d: f64| (d / res).ceil().clamp(0.0, cap) as usize;
    let (west, south) = (cells(x0 - lo[0]), cells(y0 - lo[1]));
    let (east, north) = (cells(hi[0] - x0 - w), cells(hi[1] - y0 - h));
    GridGeometry::new(
        g.rows() + south + north,
        g.cols() + west + east,
        res,
        [x0 - west as f64 * res, y0 - south as f64 * res],
    )
    .unwrap_or(*g)
}

#[allow(clippy::too_many_arguments)]
/// The plan picture: the cost map, the paths (reverse driving dashed), the
/// start (green) and goal (orange) poses with their headings, legend. Where
/// a path, the start or the goal lies beyond the map, the picture shows the
/// ground around the map too, as outside it.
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
    plan_picture(title, (cost, unknown, c_max), paths, [start, goal])
        .canvas
        .write_png(path)
}

/// [`plan_png`]'s picture: `map` is the cost, the unknown cells and C_max,
/// `poses` the start and the goal.
fn plan_picture(
    title: &str,
    (cost, unknown, c_max): (&Grid<f64>, &Grid<bool>, f64),
    paths: &[PathMark<'_>],
    [start, goal]: [[f64; 3]; 2],
) -> Picture {
    let g = *cost.geometry();
    let points = paths
        .iter()
        .flat_map(|m| m.points.iter().map(|p| p.0))
        .chain([[start[0], start[1]], [goal[0], goal[1]]]);
    let view = plan_view(&g, points);
    let listed: Vec<&str> = paths
        .iter()
        .map(|m| m.label)
        .filter(|l| !l.is_empty())
        .chain(["start", "goal"])
        .collect();
    let (mut picture, mut ly) = costmap_picture(title, cost, unknown, c_max, &listed, &view);
    let (canvas, layout) = (&mut picture.canvas, &picture.layout);
    let widths = path_widths(paths);
    for (mark, &width) in paths.iter().zip(&widths) {
        for (k, w) in mark.points.windows(2).enumerate() {
            // Reverse driving: every other piece left out, a dashed line.
            if w[1].1 < 0 && k % 2 == 1 {
                continue;
            }
            let (a, b) = (w[0].0, w[1].0);
            canvas.line(
                layout.to_px(a[0], a[1]),
                layout.to_px(b[0], b[1]),
                width,
                mark.colour,
            );
        }
    }
    let px_per_m = layout.px_per_cell / g.resolution_m();
    for (pose, colour) in [(start, START), (goal, GOAL)] {
        let c = layout.to_px_inside(pose[0], pose[1]);
        canvas.disc(c, 6.0, colour);
        let yaw = if pose[2].is_finite() { pose[2] } else { 0.0 };
        let tip = [
            c[0] + 0.8 * px_per_m * yaw.cos(),
            c[1] - 0.8 * px_per_m * yaw.sin(),
        ];
        canvas.line(c, tip, 3.0, colour);
    }
    let lx = layout.legend_origin().0;
    let mut legend = Legend {
        canvas,
        x: lx,
        y: ly,
        label_boxes: std::mem::take(&mut picture.label_boxes),
    };
    // Marks without a label are drawn but not listed (a route's replans).
    for (mark, &width) in paths.iter().zip(&widths) {
        if mark.label.is_empty() {
            continue;
        }
        // The line on a black band wider than itself: visible whatever its
        // colour (a white path on the white legend, say).
        let y = legend.y as f64 + 4.5;
        let line = width.min(4.5);
        legend.canvas.line(
            [lx as f64 + 3.0, y],
            [lx as f64 + 19.0, y],
            line + 3.0,
            BLACK,
        );
        legend.canvas.line(
            [lx as f64 + 3.0, y],
            [lx as f64 + 19.0, y],
            line,
            mark.colour,
        );
        picture.swatches.push([lx, legend.y, 22, 10]);
        legend.label(0, mark.label);
        legend.y += 18;
    }
    for (label, colour) in [("start", START), ("goal", GOAL)] {
        let y = legend.y as f64;
        legend.canvas.disc([lx as f64 + 10.0, y + 4.0], 5.0, colour);
        legend.label(0, label);
        legend.y += 18;
    }
    ly = legend.y;
    picture.label_boxes = legend.label_boxes;
    picture.canvas.text(lx, ly, "dashed: reverse", 1, BLACK);
    picture
}

/// One line of a plot.
pub struct Series<'a> {
    pub label: &'a str,
    pub colour: Rgb,
    /// (x, y) points; non-finite y values break the line.
    pub points: Vec<[f64; 2]>,
    /// The interval (low, high) about each point; empty for none,
    /// non-finite values break it. Drawn as a whisker at each point where
    /// the points have discs (at most 40), else as a tinted band behind
    /// the lines.
    pub band: Vec<[f64; 2]>,
}

/// Most points of a line drawn with a disc each (and whiskers for their intervals).
const MAX_DISCS: usize = 40;

/// A band's tint of a line's colour: a quarter of it over white.
fn tint(c: Rgb) -> Rgb {
    c.map(|v| ((u16::from(v) + 3 * 255) / 4) as u8)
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
pub const METHOD_COLOURS: [Rgb; 5] = [
    [20, 60, 200],
    [0, 170, 190],
    [230, 110, 0],
    [0, 150, 60],
    [160, 40, 170],
];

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
    let ys = panel.series.iter().flat_map(|s| {
        s.points
            .iter()
            .map(|p| p[1])
            .chain(s.band.iter().flat_map(|b| *b))
    });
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
    // Bands first, each pixel column between the two points' intervals;
    // whiskers, a few pixels apart per line so that they do not hide each other.
    for (k, s) in panel.series.iter().enumerate() {
        if s.points.len() <= MAX_DISCS {
            let dx = 4 * k as i64 - 2 * (panel.series.len() as i64 - 1);
            for (p, [l, h]) in s.points.iter().zip(&s.band) {
                if !(l.is_finite() && h.is_finite()) {
                    continue;
                }
                let ([x, yl], [_, yh]) = (to_px(p[0], *l), to_px(p[0], *h));
                let (x, top_px, bottom_px) = (x as i64 + dx, yh.min(yl) as i64, yh.max(yl) as i64);
                canvas.fill_rect(x, top_px, 1, bottom_px - top_px + 1, s.colour);
                canvas.fill_rect(x - 3, top_px, 7, 1, s.colour);
                canvas.fill_rect(x - 3, bottom_px, 7, 1, s.colour);
            }
            continue;
        }
        let spans = s.points.iter().zip(&s.band).collect::<Vec<_>>();
        for pair in spans.windows(2) {
            let ([xa, _], [la, ha]) = (*pair[0].0, *pair[0].1);
            let ([xb, _], [lb, hb]) = (*pair[1].0, *pair[1].1);
            if ![la, ha, lb, hb].iter().all(|v| v.is_finite()) {
                continue;
            }
            let (pa, pb) = (to_px(xa, la)[0], to_px(xb, lb)[0]);
            let mut px = pa.round() as i64;
            while px as f64 <= pb.round() {
                let f = if pb > pa {
                    (px as f64 - pa) / (pb - pa)
                } else {
                    0.0
                };
                let f = f.clamp(0.0, 1.0);
                let low = to_px(xa, la + f * (lb - la))[1];
                let high = to_px(xa, ha + f * (hb - ha))[1];
                let (top_px, bottom_px) = (high.min(low) as i64, high.max(low) as i64);
                canvas.fill_rect(px, top_px, 1, bottom_px - top_px + 1, tint(s.colour));
                px += 1;
            }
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
        if s.points.len() <= MAX_DISCS {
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
        // On a white box of its own: a line passing under the legend made
        // its labels unreadable.
        let label_w = panel
            .series
            .iter()
            .map(|s| Canvas::text_width(s.label, 1))
            .max();
        let box_w = 28 + label_w.unwrap_or(0) + 12;
        let box_h = 16 * panel.series.len() as i64 + 6;
        canvas.fill_rect(lx - 6, ly - 6, box_w, box_h, WHITE);
        canvas.stroke_rect(lx - 6, ly - 6, box_w, box_h, BLACK);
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
        band: Vec::new(),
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
            let [px, py] = layout.to_px(x, y);
            let i = (py as usize * info.width as usize + px as usize) * 3;
            [buf[i], buf[i + 1], buf[i + 2]]
        };
        assert_eq!(at(2.5, 3.5), LETHAL, "north row at the top");
        assert_eq!(at(0.5, 0.5), UNKNOWN, "south-west cell at the bottom left");
        assert_eq!(at(2.5, 1.5), ramp(&COST, 0.5));
    }

    #[test]
    fn a_plot_legend_stays_readable_over_its_lines() {
        // A line straight through the legend's corner of the panel (MPL's
        // flat MHD in fig6.png ran through the labels).
        let (w, h) = (720, 460);
        let flat = |label, colour, y: f64| Series {
            label,
            colour,
            points: (0..=10).map(|i| [i as f64, y]).collect(),
            band: Vec::new(),
        };
        let panel = Panel {
            title: "t",
            x_label: "x",
            y_label: "y",
            series: vec![
                flat("ours", METHOD_COLOURS[0], 0.0),
                flat("MPL", METHOD_COLOURS[1], 0.9878),
                flat("IOC", METHOD_COLOURS[2], 0.5),
            ],
            threshold: None,
            integer_y: false,
        };
        let mut canvas = Canvas::new(w as usize, h as usize, WHITE);
        draw_panel(&mut canvas, 0, 0, w, h, &panel);
        // The labels' text boxes hold only text and background.
        let (lx, ly) = (w - 20 - 110 + 28, 50 + 10);
        for row in ly..ly + 16 * 3 {
            for col in lx..lx + 8 * 4 {
                let c = canvas.pixel(col as usize, row as usize);
                assert!(
                    c == WHITE || c == BLACK,
                    "{c:?} at ({col}, {row}) in the legend"
                );
            }
        }
    }

    /// A flat 20 m map at 0.1 m, cost 0.2 everywhere.
    fn flat_map() -> (Grid<f64>, Grid<bool>) {
        let g = GridGeometry::new(200, 200, 0.1, [0.0, 0.0]).unwrap();
        (Grid::filled(g, 0.2), Grid::filled(g, false))
    }

    /// A straight west-to-east line at y = 10 m.
    fn line(y: f64) -> Vec<([f64; 2], i8)> {
        (0..=150).map(|i| ([2.5 + 0.1 * i as f64, y], 1)).collect()
    }

    /// The marks of the tracking picture: the plan, then the drive over it.
    fn planned_then_driven<'a>(
        planned: &'a [([f64; 2], i8)],
        driven: &'a [([f64; 2], i8)],
    ) -> [PathMark<'a>; 2] {
        let mark = |label, points, colour| PathMark {
            label,
            points,
            colour,
        };
        let [white, magenta] = PATH_COLOURS;
        [
            mark("planned", planned, white),
            mark("driven", driven, magenta),
        ]
    }

    #[test]
    fn every_listed_path_has_a_swatch_that_stands_out_from_the_legend() {
        let (cost, unknown) = flat_map();
        let (planned, driven) = (line(10.0), line(12.0));
        let marks = planned_then_driven(&planned, &driven);
        let start = [2.5, 10.0, 0.0];
        let p = plan_picture("t", (&cost, &unknown, 10.0), &marks, [start, start]);
        assert_eq!(p.swatches.len(), 2);
        for (&[x, y, w, h], mark) in p.swatches.iter().zip(&marks) {
            let pixels = |col: i64| (y..y + h).map(move |row| (col, row));
            let c = &p.canvas;
            let px = |(col, row): (i64, i64)| c.pixel(col as usize, row as usize);
            assert!(
                (x..x + w).flat_map(pixels).any(|q| px(q) == mark.colour),
                "{}: its colour is in its swatch",
                mark.label
            );
            // The white line on the white legend was invisible: here every
            // column of the swatch shows something other than the background.
            for col in x + 3..x + w - 3 {
                assert!(
                    pixels(col).any(|q| px(q) != WHITE),
                    "{}: column {col} of its swatch is all background",
                    mark.label
                );
            }
        }
    }

    #[test]
    fn a_path_drawn_over_another_leaves_the_first_visible() {
        // The driven trajectory follows the plan within millimetres: drawn
        // over it, it hid the plan entirely.
        let (cost, unknown) = flat_map();
        let (planned, driven) = (line(10.0), line(10.004));
        let marks = planned_then_driven(&planned, &driven);
        let start = [2.5, 10.0, 0.0];
        let goal = [17.5, 10.0, 0.0];
        let p = plan_picture("t", (&cost, &unknown, 10.0), &marks, [start, goal]);
        // Along the line, away from the start and goal discs, above and
        // below the driven line, the planned colour shows.
        let [_, y] = p.layout.to_px(10.0, 10.0);
        for x in [5.0, 8.0, 11.0, 14.0] {
            let [px, _] = p.layout.to_px(x, 10.0);
            let column: Vec<Rgb> = (y as i64 - 6..y as i64 + 6)
                .map(|row| p.canvas.pixel(px as usize, row as usize))
                .collect();
            let first = column.iter().position(|&c| c == PATH_COLOURS[0]);
            let last = column.iter().rposition(|&c| c == PATH_COLOURS[0]);
            let driven = column.iter().position(|&c| c == PATH_COLOURS[1]);
            assert!(
                matches!((first, driven, last), (Some(a), Some(d), Some(b)) if a < d && d < b),
                "at x = {x} m: the plan shows on both sides of the driven line: {column:?}"
            );
        }
    }

    #[test]
    fn the_start_and_goal_and_paths_beyond_the_map_are_in_the_picture() {
        // run --sim draws its final cost map, which has rolled on with the
        // robot: the start it lists lay 5 m west of it, outside the image.
        let g = GridGeometry::new(200, 200, 0.1, [7.0, 0.0]).unwrap();
        let (cost, unknown) = (Grid::filled(g, 0.2), Grid::filled(g, false));
        let driven: Vec<([f64; 2], i8)> = (0..=150)
            .map(|i| ([2.5 + 0.1 * i as f64, 10.0], 1))
            .collect();
        let marks = [PathMark {
            label: "driven",
            points: &driven,
            colour: PATH_COLOURS[0],
        }];
        let (start, goal) = ([2.5, 10.0, 0.0], [17.5, 10.0, 0.0]);
        let p = plan_picture("t", (&cost, &unknown, 10.0), &marks, [start, goal]);
        let (w, h) = (p.canvas.width() as f64, p.canvas.height() as f64);
        for (what, [x, y]) in [("start", [2.5, 10.0]), ("goal", [17.5, 10.0])] {
            let [px, py] = p.layout.to_px(x, y);
            assert!(
                (0.0..w).contains(&px) && (0.0..h).contains(&py),
                "{what} at ({px}, {py}) is outside the {w} × {h} image"
            );
        }
        let [px, py] = p.layout.to_px(2.5, 10.0);
        assert_eq!(p.canvas.pixel(px as usize, py as usize), START);
        // Points on the map, however near its edge, add no ground beyond it.
        let (cost, unknown) = flat_map();
        let edge = [([0.05, 0.05], 1), ([19.95, 19.95], 1)];
        let marks = [PathMark {
            label: "driven",
            points: &edge,
            colour: PATH_COLOURS[0],
        }];
        let on = plan_picture("t", (&cost, &unknown, 10.0), &marks, [start, goal]);
        assert_eq!(on.layout.view, *cost.geometry());
        // A goal a million km away is drawn at the picture's edge, and the
        // picture stays bounded.
        let far = [1e9, 10.0, 0.0];
        let p = plan_picture("t", (&cost, &unknown, 10.0), &marks, [start, far]);
        assert!(p.canvas.width() < 2000, "{}", p.canvas.width());
        let [px, py] = p.layout.to_px_inside(1e9, 10.0);
        assert_eq!(p.canvas.pixel(px as usize - 1, py as usize), GOAL);
    }

    #[test]
    fn titles_and_legend_labels_fit_on_small_maps() {
        let g = GridGeometry::new(4, 4, 1.0, [0.0, 0.0]).unwrap();
        let (cost, unknown) = (Grid::filled(g, 0.5), Grid::filled(g, false));
        let points = [([0.5, 0.5], 1), ([3.5, 3.5], 1)];
        let marks = [PathMark {
            label: "IOC (planned, not driven)",
            points: &points,
            colour: PATH_COLOURS[1],
        }];
        let (a, b) = ([0.5, 0.5, 0.0], [3.5, 3.5, 0.0]);
        let title = "Plan on the learned risk cost";
        let plan = plan_picture(title, (&cost, &unknown, 1.0), &marks, [a, b]);
        let (costmap, _) = costmap_picture(title, &cost, &unknown, 1.0, &[], &g);
        let region = RegionMark {
            center_m: [1.0, 1.0],
            radius_m: 0.5,
        };
        let dem = Grid::filled(g, 1.0);
        let drives = vec![vec![[0.5, 0.5], [3.5, 3.5]]];
        let scenario = scenario_picture(title, &dem, &drives, "drives", Some((&region, &region)));
        for (what, p) in [
            ("plan", plan),
            ("cost map", costmap),
            ("scenario", scenario),
        ] {
            let width = p.canvas.width() as i64;
            let [x, _, w, _] = p.title_box;
            assert_eq!(w, Canvas::text_width(title, TITLE_SCALE));
            assert!(
                x + w <= width,
                "{what}: the title ends at {} of {width}",
                x + w
            );
            assert!(!p.label_boxes.is_empty());
            for [x, _, w, _] in &p.label_boxes {
                assert!(
                    x + w <= width,
                    "{what}: a label ends at {} of {width}",
                    x + w
                );
            }
        }
    }
}
