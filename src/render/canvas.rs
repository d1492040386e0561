//! An RGB raster with the few drawing operations map pictures need, and PNG output.

use std::path::Path;

use font8x8::UnicodeFonts;
use thiserror::Error;

pub type Rgb = [u8; 3];

pub const WHITE: Rgb = [255, 255, 255];
pub const BLACK: Rgb = [0, 0, 0];

#[derive(Debug, Error)]
#[error("{path}: cannot write PNG: {message}")]
pub struct PngError {
    pub path: String,
    pub message: String,
}

#[derive(Debug, Clone)]
pub struct Canvas {
    width: usize,
    height: usize,
    pixels: Vec<Rgb>,
}

impl Canvas {
    pub fn new(width: usize, height: usize, background: Rgb) -> Self {
        Self {
            width,
            height,
            pixels: vec![background; width * height],
        }
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }

    pub fn pixel(&self, x: usize, y: usize) -> Rgb {
        self.pixels[y * self.width + x]
    }

    /// Set a pixel; points outside the canvas are ignored.
    pub fn put(&mut self, x: i64, y: i64, colour: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            self.pixels[y as usize * self.width + x as usize] = colour;
        }
    }

    /// Fill a rectangle, clipped to the canvas (any size, any place).
    pub fn fill_rect(&mut self, x: i64, y: i64, w: i64, h: i64, colour: Rgb) {
        let (x0, y0) = (x.max(0), y.max(0));
        let x1 = x.saturating_add(w.max(0)).min(self.width as i64);
        let y1 = y.saturating_add(h.max(0)).min(self.height as i64);
        for yy in y0..y1 {
            for xx in x0..x1 {
                self.put(xx, yy, colour);
            }
        }
    }

    pub fn stroke_rect(&mut self, x: i64, y: i64, w: i64, h: i64, colour: Rgb) {
        self.fill_rect(x, y, w, 1, colour);
        self.fill_rect(x, y + h - 1, w, 1, colour);
        self.fill_rect(x, y, 1, h, colour);
        self.fill_rect(x + w - 1, y, 1, h, colour);
    }

    /// A line of the given width in pixels (a disc stamped along it). Only
    /// the part near the canvas is drawn, so the work is bounded by the
    /// canvas's size whatever the end points.
    pub fn line(&mut self, from: [f64; 2], to: [f64; 2], width: f64, colour: Rgb) {
        let pad = width + 1.0;
        let bounds = [
            -pad,
            -pad,
            self.width as f64 + pad,
            self.height as f64 + pad,
        ];
        let Some((from, to)) = clip(from, to, bounds) else {
            return;
        };
        let len = (to[0] - from[0]).hypot(to[1] - from[1]);
        let steps = (len * 2.0).ceil().max(1.0) as usize;
        for i in 0..=steps {
            let f = i as f64 / steps as f64;
            self.disc(
                [
                    from[0] + f * (to[0] - from[0]),
                    from[1] + f * (to[1] - from[1]),
                ],
                width / 2.0,
                colour,
            );
        }
    }

    pub fn disc(&mut self, centre: [f64; 2], radius: f64, colour: Rgb) {
        let r = radius.max(0.5);
        let (x0, x1) = (
            (centre[0] - r).floor() as i64,
            (centre[0] + r).ceil() as i64,
        );
        let (y0, y1) = (
            (centre[1] - r).floor() as i64,
            (centre[1] + r).ceil() as i64,
        );
        for y in y0..=y1 {
            for x in x0..=x1 {
                if (x as f64 + 0.5 - centre[0]).hypot(y as f64 + 0.5 - centre[1]) <= r {
                    self.put(x, y, colour);
                }
            }
        }
    }

    pub fn circle(&mut self, centre: [f64; 2], radius: f64, width: f64, colour: Rgb) {
        let n = (radius * 8.0).ceil().max(16.0) as usize;
        for i in 0..n {
            let (a0, a1) = (
                i as f64 / n as f64 * std::f64::consts::TAU,
                (i + 1) as f64 / n as f64 * std::f64::consts::TAU,
            );
            self.line(
                [centre[0] + radius * a0.cos(), centre[1] + radius * a0.sin()],
                [centre[0] + radius * a1.cos(), centre[1] + radius * a1.sin()],
                width,
                colour,
            );
        }
    }

    /// Width (px) of `text` in the 8 × 8 font at `scale`, as [`Canvas::text`] draws it.
    pub fn text_width(text: &str, scale: i64) -> i64 {
        8 * scale * text.chars().count() as i64
    }

    /// Text in the 8 × 8 font, each font pixel `scale` × `scale`; top-left at (x, y).
    /// Returns the width drawn.
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: i64, colour: Rgb) -> i64 {
        let mut cx = x;
        for ch in text.chars() {
            let glyph = font8x8::BASIC_FONTS
                .get(ch)
                .or_else(|| font8x8::LATIN_FONTS.get(ch))
                .or_else(|| font8x8::GREEK_FONTS.get(ch))
                .unwrap_or([0; 8]);
            for (gy, bits) in glyph.iter().enumerate() {
                for gx in 0..8 {
                    if bits & (1 << gx) != 0 {
                        self.fill_rect(
                            cx + gx * scale,
                            y + gy as i64 * scale,
                            scale,
                            scale,
                            colour,
                        );
                    }
                }
            }
            cx += 8 * scale;
        }
        cx - x
    }

    /// Write as an 8-bit RGB PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), PngError> {
        let err = |message: String| PngError {
            path: path.display().to_string(),
            message,
        };
        let mut file = crate::files::AtomicFile::create(path).map_err(|e| err(e.to_string()))?;
        let mut encoder = png::Encoder::new(&mut file, self.width as u32, self.height as u32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(|e| err(e.to_string()))?;
        let bytes: Vec<u8> = self.pixels.iter().flatten().copied().collect();
        writer
            .write_image_data(&bytes)
            .map_err(|e| err(e.to_string()))?;
        writer.finish().map_err(|e| err(e.to_string()))?;
        file.commit().map_err(|e| err(e.to_string()))
    }
}

/// The part of the segment `a`–`b` inside `[x0, y0, x1, y1]` (Liang–Barsky);
/// `None` if none is, or an end point is not finite.
fn clip(a: [f64; 2], b: [f64; 2], [x0, y0, x1, y1]: [f64; 4]) -> Option<([f64; 2], [f64; 2])> {
    if !a.iter().chain(&b).all(|v| v.is_finite()) {
        return None;
    }
    let d = [b[0] - a[0], b[1] - a[1]];
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-d[0], a[0] - x0),
        (d[0], x1 - a[0]),
        (-d[1], a[1] - y0),
        (d[1], y1 - a[1]),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    (t0 <= t1).then(|| {
        (
            [a[0] + t0 * d[0], a[1] + t0 * d[1]],
            [a[0] + t1 * d[0], a[1] + t1 * d[1]],
        )
    })
}

/// Linear interpolation through colour stops at even spacing over [0, 1].
pub fn ramp(stops: &[Rgb], t: f64) -> Rgb {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let pos = t * (stops.len() - 1) as f64;
    let i = (pos.floor() as usize).min(stops.len() - 2);
    let f = pos - i as f64;
    let mix = |a: u8, b: u8| (a as f64 + f * (b as f64 - a as f64)).round() as u8;
    [
        mix(stops[i][0], stops[i + 1][0]),
        mix(stops[i][1], stops[i + 1][1]),
        mix(stops[i][2], stops[i + 1][2]),
    ]
}

/// Scale a colour's brightness by `k` (0 = black, 1 = unchanged).
pub fn shade(c: Rgb, k: f64) -> Rgb {
    let s = |v: u8| (v as f64 * k).round().clamp(0.0, 255.0) as u8;
    [s(c[0]), s(c[1]), s(c[2])]
}
