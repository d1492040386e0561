//! The Ouster twin: the 128 beams of an OS0-128's metadata ray-cast over a
//! height field from a moving sensor pose, encoded as the sensor's own
//! packets (either profile) and, for a live stream, sent over UDP at the
//! sensor's rate. The same bytes as the device: the driver cannot tell.
//!
//! Each pixel's ray is the one [`XyzLut`] decodes, so a decoded return lies
//! on the surface to the millimetre of the range field.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use crate::geometry::Transform;
use crate::ouster::{Metadata, XyzLut, encode_packet};

/// Cells per side of a tile of the height bound used to skip empty air.
const TILE: usize = 8;

/// What is wrong with a height field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FieldError {
    #[error("{got} heights for {rows} × {cols} cells")]
    Size {
        got: usize,
        rows: usize,
        cols: usize,
    },
    #[error("the resolution is {0} m: it must be a positive finite number")]
    Resolution(f64),
    #[error("the origin {0:?} is not finite")]
    Origin([f64; 2]),
}

/// A terrain as heights on a grid (row `r` at y = origin_y + (r + ½)·res,
/// column `c` likewise in x; non-finite heights are unknown: rays pass
/// through them), with a
/// per-tile upper bound of the surface so that rays cross open air in
/// strides.
#[derive(Debug, Clone)]
pub struct HeightField {
    heights_m: Vec<f64>,
    rows: usize,
    cols: usize,
    origin_m: [f64; 2],
    resolution_m: f64,
    /// Highest known height within each tile and one cell around it (what
    /// the bilinear surface inside the tile can reach); −∞ if none.
    tile_max: Vec<f64>,
    tiles: [usize; 2],
    /// Lowest and highest known heights (∞ and −∞ when none is known).
    min_m: f64,
    max_m: f64,
}

impl HeightField {
    pub fn new(
        heights_m: Vec<f64>,
        rows: usize,
        cols: usize,
        origin_m: [f64; 2],
        resolution_m: f64,
    ) -> Result<Self, FieldError> {
        if rows.checked_mul(cols) != Some(heights_m.len()) || rows == 0 || cols == 0 {
            return Err(FieldError::Size {
                got: heights_m.len(),
                rows,
                cols,
            });
        }
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(FieldError::Resolution(resolution_m));
        }
        if !origin_m.iter().all(|v| v.is_finite()) {
            return Err(FieldError::Origin(origin_m));
        }
        let tiles = [cols.div_ceil(TILE), rows.div_ceil(TILE)];
        let mut tile_max = vec![f64::NEG_INFINITY; tiles[0] * tiles[1]];
        for (r, row) in heights_m.chunks(cols).enumerate() {
            for (c, &h) in row.iter().enumerate() {
                if !h.is_finite() {
                    continue;
                }
                // The cell counts for every tile it borders.
                let (t0, t1) = (
                    c.saturating_sub(1) / TILE,
                    ((c + 1) / TILE).min(tiles[0] - 1),
                );
                let (s0, s1) = (
                    r.saturating_sub(1) / TILE,
                    ((r + 1) / TILE).min(tiles[1] - 1),
                );
                for ty in s0..=s1 {
                    for tx in t0..=t1 {
                        let m = &mut tile_max[ty * tiles[0] + tx];
                        *m = m.max(h);
                    }
                }
            }
        }
        let max_m = tile_max.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let min_m = heights_m
            .iter()
            .copied()
            .filter(|h| h.is_finite())
            .fold(f64::INFINITY, f64::min);
        Ok(Self {
            heights_m,
            rows,
            cols,
            origin_m,
            resolution_m,
            tile_max,
            tiles,
            min_m,
            max_m,
        })
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    pub fn heights_m(&self) -> &[f64] {
        &self.heights_m
    }

    /// Height at (x, y): see [`bilinear_height`].
    pub fn height(&self, x: f64, y: f64) -> Option<f64> {
        bilinear_height(
            &self.heights_m,
            self.rows,
            self.cols,
            self.origin_m,
            self.resolution_m,
            x,
            y,
        )
    }

    /// Where along the ray `origin + t·dir` (|dir| = 1, t in m) it meets
    /// the surface, for t in [t_min, t_max]; `None` if it does not (or any
    /// input is not finite, t_max excepted). Samples the ray half a cell
    /// apart (horizontally) where the surface may be within reach, strides
    /// a whole tile where the ray is above the tile's highest point, then
    /// bisects the crossing to 0.1 mm. Sampling is approximate where a ray
    /// grazes a feature narrower than half a cell (the apex of a one-cell
    /// spike): it may pass it or meet it up to a step late.
    pub fn cast(&self, origin: [f64; 3], dir: [f64; 3], t_min: f64, t_max: f64) -> Option<f64> {
        let finite = origin.iter().chain(&dir).all(|v| v.is_finite()) && t_min.is_finite();
        if !finite || t_max.is_nan() || self.max_m < self.min_m {
            return None;
        }
        let res = self.resolution_m;
        let [x0, y0] = self.origin_m;
        let (x1, y1) = (x0 + self.cols as f64 * res, y0 + self.rows as f64 * res);
        // Clip to the map's footprint (slab method).
        let (mut lo, mut hi) = (t_min, t_max);
        for (o, d, a, b) in [(origin[0], dir[0], x0, x1), (origin[1], dir[1], y0, y1)] {
            if d.abs() < 1e-12 {
                if o < a || o >= b {
                    return None;
                }
            } else {
                let (ta, tb) = ((a - o) / d, (b - o) / d);
                lo = lo.max(ta.min(tb));
                hi = hi.min(ta.max(tb));
            }
        }
        // The slab between the lowest and highest point of the surface: a
        // ray meets the surface only there.
        let z_at = |t: f64| origin[2] + t * dir[2];
        if dir[2].abs() < 1e-12 {
            if origin[2] < self.min_m || origin[2] > self.max_m {
                return None;
            }
        } else {
            let (ta, tb) = (
                (self.min_m - origin[2]) / dir[2],
                (self.max_m - origin[2]) / dir[2],
            );
            lo = lo.max(ta.min(tb));
            hi = hi.min(ta.max(tb));
        }
        if lo.is_nan() || lo > hi || !hi.is_finite() {
            return None;
        }
        let horizontal = dir[0].hypot(dir[1]);
        let step = (0.5 * res / horizontal.max(1e-9)).min(0.5);
        let gap = |t: f64| {
            let (x, y) = (origin[0] + t * dir[0], origin[1] + t * dir[1]);
            self.height(x, y).map(|h| z_at(t) - h)
        };
        let mut t = lo;
        // The last sample above the surface (or over unknown ground).
        let mut last: Option<f64> = None;
        // Nudge inside tiles when striding across their edges.
        let nudge = 1e-6 * res;
        while t <= hi {
            let (x, y) = (origin[0] + t * dir[0], origin[1] + t * dir[1]);
            let tx = (((x - x0) / (TILE as f64 * res)).floor() as isize)
                .clamp(0, self.tiles[0] as isize - 1) as usize;
            let ty = (((y - y0) / (TILE as f64 * res)).floor() as isize)
                .clamp(0, self.tiles[1] as isize - 1) as usize;
            let top = self.tile_max[ty * self.tiles[0] + tx];
            // Where the ray leaves this tile.
            let mut exit = hi;
            for (o, d, a, k) in [(origin[0], dir[0], x0, tx), (origin[1], dir[1], y0, ty)] {
                if d.abs() > 1e-12 {
                    let edge = a + (k + usize::from(d > 0.0)) as f64 * TILE as f64 * res;
                    exit = exit.min((edge - o) / d);
                }
            }
            if z_at(t).min(z_at(exit)) > top {
                last = None;
                t = exit.max(t) + nudge;
                continue;
            }
            // Half-cell steps through this tile.
            let end = exit.min(hi);
            loop {
                match gap(t) {
                    Some(g) if g <= 0.0 => {
                        return Some(match last {
                            Some(ta) => bisect(&gap, ta, t),
                            None => t,
                        });
                    }
                    // Above, or over unknown ground (which `bisect` takes as above).
                    _ => last = Some(t),
                }
                t += step;
                if t > end {
                    break;
                }
            }
        }
        // The end of the range itself.
        match (last, gap(hi)) {
            (Some(ta), Some(g)) if g <= 0.0 => Some(bisect(&gap, ta, hi)),
            _ => None,
        }
    }
}

/// The crossing of `gap` between `a` (above the surface) and `b` (at or
/// below), to 0.1 mm.
fn bisect(gap: &impl Fn(f64) -> Option<f64>, mut a: f64, mut b: f64) -> f64 {
    while b - a > 1e-4 {
        let m = 0.5 * (a + b);
        match gap(m) {
            Some(g) if g <= 0.0 => b = m,
            // Above, or a hole in the data between two surface points.
            _ => a = m,
        }
    }
    b
}

/// Height of a grid at (x, y), bilinear between cell centres (clamped
/// within half a cell of the edge), the unknown (non-finite) corners left
/// out and the weights of the others renormalised; `None` off the grid or
/// where all four are unknown, or when `heights_m` is not `rows × cols`.
/// Row-major heights, row `r` at
/// y = origin_y + (r + ½)·res. The one surface the simulated robot drives
/// on and the Ouster twin sees.
pub fn bilinear_height(
    heights_m: &[f64],
    rows: usize,
    cols: usize,
    origin_m: [f64; 2],
    resolution_m: f64,
    x: f64,
    y: f64,
) -> Option<f64> {
    if rows.checked_mul(cols) != Some(heights_m.len()) {
        return None;
    }
    let [x0, y0] = origin_m;
    let (gx, gy) = ((x - x0) / resolution_m, (y - y0) / resolution_m);
    if !(gx >= 0.0 && gy >= 0.0 && gx < cols as f64 && gy < rows as f64) {
        return None;
    }
    let fx = (gx - 0.5).clamp(0.0, (cols - 1) as f64);
    let fy = (gy - 0.5).clamp(0.0, (rows - 1) as f64);
    // Non-negative: truncation is floor (and no library call).
    let (c0, r0) = (fx as usize, fy as usize);
    let (c1, r1) = ((c0 + 1).min(cols - 1), (r0 + 1).min(rows - 1));
    let (tx, ty) = (fx - c0 as f64, fy - r0 as f64);
    let corners = [
        (r0, c0, (1.0 - tx) * (1.0 - ty)),
        (r0, c1, tx * (1.0 - ty)),
        (r1, c0, (1.0 - tx) * ty),
        (r1, c1, tx * ty),
    ];
    let (mut sum, mut weight) = (0.0, 0.0);
    for (r, c, w) in corners {
        let z = heights_m[r * cols + c];
        if z.is_finite() {
            sum += w * z;
            weight += w;
        }
    }
    (weight > 1e-12).then(|| sum / weight)
}

/// How the twin senses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwinConfig {
    /// Returns nearer than this are not reported (m; the OS0's blind zone).
    pub min_range_m: f64,
    /// Nor farther (m).
    pub max_range_m: f64,
    /// Standard deviation of Gaussian range noise (m); 0 for exact ranges.
    pub range_noise_m: f64,
    /// Seed of the noise; each frame draws from seed and frame id.
    pub seed: u64,
}

impl Default for TwinConfig {
    fn default() -> Self {
        Self {
            min_range_m: 0.3,
            max_range_m: 50.0,
            range_noise_m: 0.0,
            seed: 1,
        }
    }
}

/// The simulated sensor: casts frames and encodes their packets into
/// buffers allocated once.
#[derive(Debug)]
pub struct OusterTwin {
    meta: Metadata,
    lut: XyzLut,
    config: TwinConfig,
    /// The last cast frame, row-major (row, column), mm; 0 = no return.
    ranges_mm: Vec<u32>,
    column_ts_ns: Vec<u64>,
    packet: Vec<u8>,
    /// The range noise of the frame being cast.
    noise: Gaussian,
}

impl OusterTwin {
    /// `config.max_range_m` is capped at what the profile's range field
    /// holds (RNG19: 524.287 m, LEGACY: 1048.575 m).
    pub fn new(meta: Metadata, mut config: TwinConfig) -> Self {
        let field_max_m = match meta.profile {
            crate::ouster::Profile::Legacy => 1_048.575,
            crate::ouster::Profile::Rng19 => 524.287,
        };
        config.max_range_m = config.max_range_m.min(field_max_m);
        let lut = XyzLut::new(&meta);
        let (rows, cols) = (meta.pixels_per_column, meta.columns_per_frame);
        Self {
            packet: Vec::with_capacity(meta.packet_size()),
            meta,
            lut,
            ranges_mm: vec![0; rows * cols],
            column_ts_ns: vec![0; cols],
            noise: Gaussian::new(config.seed),
            config,
        }
    }

    pub fn metadata(&self) -> &Metadata {
        &self.meta
    }

    /// Time between frames (ns).
    pub fn frame_period_ns(&self) -> u64 {
        1_000_000_000 / self.meta.frame_rate_hz.max(1) as u64
    }

    /// The last cast frame's ranges, row-major (row, column), mm.
    pub fn ranges_mm(&self) -> &[u32] {
        &self.ranges_mm
    }

    /// Cast one frame that starts at `t0_ns`: column `v` is measured at
    /// t0 + v·period/columns, from the sensor pose `pose_at` gives for that
    /// time (so a moving sensor smears the frame as a real one does).
    /// Columns outside the metadata's column window stay empty.
    pub fn cast(
        &mut self,
        field: &HeightField,
        t0_ns: u64,
        frame_id: u16,
        pose_at: &mut dyn FnMut(u64) -> Transform,
    ) {
        self.begin_frame(frame_id);
        let cols = self.meta.columns_per_frame;
        self.cast_columns(field, t0_ns, 0..cols, pose_at);
    }

    /// Start casting frame `frame_id` piece by piece
    /// ([`cast_columns`](Self::cast_columns)), as a sensor measures it:
    /// the same ranges as [`cast`](Self::cast) when every column is cast in
    /// order.
    pub fn begin_frame(&mut self, frame_id: u16) {
        self.noise = Gaussian::new(self.config.seed ^ (u64::from(frame_id) << 32));
        self.ranges_mm.fill(0);
    }

    /// Cast columns `columns` of the frame begun, which starts at `t0_ns`.
    pub fn cast_columns(
        &mut self,
        field: &HeightField,
        t0_ns: u64,
        columns: std::ops::Range<usize>,
        pose_at: &mut dyn FnMut(u64) -> Transform,
    ) {
        let (rows, cols) = (self.meta.pixels_per_column, self.meta.columns_per_frame);
        let period = self.frame_period_ns();
        let c = self.config;
        let [first, last] = self.meta.column_window;
        for v in columns.start..columns.end.min(cols) {
            let t = t0_ns + period * v as u64 / cols as u64;
            self.column_ts_ns[v] = t;
            if v < first || v > last {
                continue;
            }
            let pose = pose_at(t);
            for u in 0..rows {
                let (o, d) = self.lut.ray(u, v);
                let origin = pose.apply(o.map(f64::from));
                let dir = pose.rotate(d.map(f64::from));
                if let Some(hit) = field.cast(origin, dir, c.min_range_m, c.max_range_m) {
                    let r = if c.range_noise_m > 0.0 {
                        hit + c.range_noise_m * self.noise.next()
                    } else {
                        hit
                    };
                    if (c.min_range_m..=c.max_range_m).contains(&r) {
                        self.ranges_mm[u * cols + v] = (r * 1e3).round() as u32;
                    }
                }
            }
        }
    }

    /// Packet `index` of the frame cast (its columns cast already).
    pub fn packet(&mut self, frame_id: u16, index: usize) -> &[u8] {
        let (per, cols) = (self.meta.columns_per_packet, self.meta.columns_per_frame);
        let (ranges, ts) = (&self.ranges_mm, &self.column_ts_ns);
        encode_packet(
            &self.meta,
            frame_id,
            (index * per).min(cols.saturating_sub(per)),
            |v| ts[v],
            |u, v| ranges[u * cols + v],
            &mut self.packet,
        );
        &self.packet
    }

    /// Frames `0..frames` cast one after another, the sensor's frame period
    /// apart from `t0_ns`, as the datagrams a capture of them holds: each
    /// packet with its frame's start time (s). What tests record into a
    /// pcap or pcapng file.
    pub fn record(
        &mut self,
        field: &HeightField,
        t0_ns: u64,
        frames: u16,
        pose_at: &mut dyn FnMut(u64) -> Transform,
    ) -> Vec<(f64, Vec<u8>)> {
        let mut datagrams = Vec::new();
        for k in 0..frames {
            let t_ns = t0_ns + u64::from(k) * self.frame_period_ns();
            self.cast(field, t_ns, k, pose_at);
            let _ = self.packets(k, |p| {
                datagrams.push((t_ns as f64 * 1e-9, p.to_vec()));
                Ok::<_, std::convert::Infallible>(())
            });
        }
        datagrams
    }

    /// The last cast frame as the sensor's packets, in order, each handed
    /// to `send`; stops at the first error.
    pub fn packets<E>(
        &mut self,
        frame_id: u16,
        mut send: impl FnMut(&[u8]) -> Result<(), E>,
    ) -> Result<(), E> {
        let (per, cols) = (self.meta.columns_per_packet, self.meta.columns_per_frame);
        for p in 0..cols / per {
            let (ranges, ts) = (&self.ranges_mm, &self.column_ts_ns);
            encode_packet(
                &self.meta,
                frame_id,
                p * per,
                |v| ts[v],
                |u, v| ranges[u * cols + v],
                &mut self.packet,
            );
            send(&self.packet)?;
        }
        Ok(())
    }

    /// Stream `frames` frames over UDP as the sensor does: frame `k` is
    /// measured from `t0_ns + k·period` with the sensor at `sensor_at(t)`,
    /// and its packet `p` of `n` leaves at `start + k·period + p·period/n`.
    /// A second thread casts and encodes frame k + 1 while this one sends
    /// frame k, so the cast's time (it must be under a period) does not
    /// bunch the packets. Sends from `socket` to `dest`; returns what was
    /// sent.
    pub fn stream_udp(
        &mut self,
        field: &HeightField,
        frames: u16,
        t0_ns: u64,
        sensor_at: &mut (dyn FnMut(u64) -> Transform + Send),
        to: (&UdpSocket, SocketAddr),
        start: Instant,
    ) -> std::io::Result<StreamStats> {
        let count = u64::from(frames);
        self.stream_udp_while(field, t0_ns, sensor_at, to, start, &|k| k < count)
    }

    /// [`stream_udp`](Self::stream_udp) for as long as `go_on(k)` says
    /// frame `k` is wanted (frame ids wrap at 16 bits, as the sensor's do).
    pub fn stream_udp_while(
        &mut self,
        field: &HeightField,
        t0_ns: u64,
        sensor_at: &mut (dyn FnMut(u64) -> Transform + Send),
        (socket, dest): (&UdpSocket, SocketAddr),
        start: Instant,
        go_on: &(dyn Fn(u64) -> bool + Sync),
    ) -> std::io::Result<StreamStats> {
        let period_ns = self.frame_period_ns();
        let n = (self.meta.columns_per_frame / self.meta.columns_per_packet) as u64;
        let mut stats = StreamStats::default();
        std::thread::scope(|scope| {
            let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<Vec<u8>>>(1);
            let twin = &mut *self;
            scope.spawn(move || {
                let mut k = 0u64;
                while go_on(k) {
                    let id = k as u16;
                    twin.cast(field, t0_ns + k * period_ns, id, sensor_at);
                    let mut packets = Vec::with_capacity(n as usize);
                    let _ = twin.packets(id, |p| {
                        packets.push(p.to_vec());
                        Ok::<_, ()>(())
                    });
                    if tx.send(packets).is_err() {
                        return;
                    }
                    k += 1;
                }
            });
            let mut k = 0u64;
            while let Ok(packets) = rx.recv() {
                for (p, bytes) in packets.iter().enumerate() {
                    let due = start
                        + Duration::from_nanos(k * period_ns + period_ns * p as u64 / n.max(1));
                    let now = Instant::now();
                    if due > now {
                        std::thread::sleep(due - now);
                    } else if now - due > Duration::from_nanos(period_ns / n.max(1)) {
                        stats.late += 1;
                    }
                    socket.send_to(bytes, dest)?;
                    stats.packets += 1;
                }
                stats.frames += 1;
                k += 1;
            }
            Ok(stats)
        })
    }
}

/// What [`OusterTwin::stream_udp`] sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    pub frames: u32,
    pub packets: u32,
    /// Packets that left more than a packet interval after their time.
    pub late: u32,
}

/// Standard normal draws (SplitMix64 and Box–Muller): the twin's range
/// noise, reproducible from a seed.
#[derive(Debug)]
struct Gaussian {
    state: u64,
    spare: Option<f64>,
}

impl Gaussian {
    fn new(seed: u64) -> Self {
        Self {
            state: seed,
            spare: None,
        }
    }

    fn uniform(&mut self) -> f64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn next(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let (a, b) = (self.uniform(), self.uniform());
        let r = (-2.0 * a.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * b).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(h: f64) -> HeightField {
        HeightField::new(vec![h; 100 * 100], 100, 100, [-5.0, -5.0], 0.1).unwrap()
    }

    #[test]
    fn a_ray_meets_a_flat_ground_where_geometry_says() {
        let f = flat(0.25);
        let d = [0.6f64, 0.0, -0.8];
        let t = f.cast([0.0, 0.0, 1.25], d, 0.0, 50.0).unwrap();
        assert!((t - 1.25).abs() < 2e-4, "{t}");
        // Upward and level rays above the ground meet nothing.
        assert_eq!(f.cast([0.0, 0.0, 1.0], [0.0, 0.6, 0.8], 0.0, 50.0), None);
        assert_eq!(f.cast([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 0.0, 50.0), None);
        // Beyond the range limit: none.
        assert_eq!(f.cast([0.0, 0.0, 1.25], d, 0.0, 1.0), None);
    }

    #[test]
    fn a_thin_wall_is_not_skipped() {
        // One column of cells 1 m high in a flat field: a grazing ray from
        // afar must stop at it, not stride over it.
        let mut h = vec![0.0; 100 * 100];
        for r in 0..100 {
            h[r * 100 + 70] = 1.0;
        }
        let f = HeightField::new(h, 100, 100, [-5.0, -5.0], 0.1).unwrap();
        let d = [1.0f64, 0.0, -0.01];
        let norm = (1.0 + 1e-4f64).sqrt();
        let d = d.map(|x| x / norm);
        let t = f.cast([-4.0, 0.0, 0.5], d, 0.0, 50.0).unwrap();
        let x = -4.0 + t * d[0];
        assert!((1.85..2.1).contains(&x), "hit at x = {x}");
    }

    #[test]
    fn unknown_cells_let_rays_through_and_bad_fields_are_refused() {
        let mut h = vec![0.0; 100 * 100];
        for v in h.iter_mut().take(100 * 60) {
            *v = f64::NAN;
        }
        let f = HeightField::new(h, 100, 100, [-5.0, -5.0], 0.1).unwrap();
        // Straight down over unknown cells: no return; over known: one.
        assert_eq!(f.cast([0.0, -3.0, 1.0], [0.0, 0.0, -1.0], 0.0, 5.0), None);
        assert!(
            f.cast([0.0, 3.0, 1.0], [0.0, 0.0, -1.0], 0.0, 5.0)
                .is_some()
        );
        assert!(matches!(
            HeightField::new(vec![0.0; 3], 2, 2, [0.0; 2], 0.1),
            Err(FieldError::Size { .. })
        ));
        assert!(HeightField::new(vec![0.0; 4], 2, 2, [0.0; 2], f64::NAN).is_err());
        assert!(HeightField::new(vec![0.0; 4], 2, 2, [f64::INFINITY, 0.0], 0.1).is_err());
    }

    /// The first crossing by 0.1 mm steps from t = 0: the reference.
    fn brute(f: &HeightField, o: [f64; 3], d: [f64; 3], max: f64) -> Option<f64> {
        let mut t = 0.0;
        while t <= max {
            let p = [0, 1, 2].map(|i| o[i] + t * d[i]);
            if f.height(p[0], p[1]).is_some_and(|h| p[2] <= h) {
                return Some(t);
            }
            t += 1e-4;
        }
        None
    }

    fn unit(d: [f64; 3]) -> [f64; 3] {
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        d.map(|x| x / n)
    }

    #[test]
    fn rays_from_off_the_map_and_across_holes_meet_the_ground_on_time() {
        // Ground sloping up in x, a hole of unknown cells in the middle.
        let mut h: Vec<f64> = (0..100 * 100)
            .map(|i| 0.05 * (i % 100) as f64 * 0.1)
            .collect();
        for r in 40..60 {
            for c in 40..60 {
                h[r * 100 + c] = f64::NAN;
            }
        }
        let f = HeightField::new(h, 100, 100, [-5.0, -5.0], 0.1).unwrap();
        for (o, d) in [
            // From beyond the +x edge, down and back over the map.
            ([6.0, 0.3, 1.0], [-1.0, 0.05, -0.12]),
            // From beyond a corner.
            ([-6.0, -6.0, 2.0], [1.0, 1.0, -0.2]),
            // Across the hole to the known ground behind it.
            ([-1.5, 0.1, 0.6], [1.0, 0.0, -0.09]),
        ] {
            let d = unit(d);
            let want = brute(&f, o, d, 30.0).expect("the reference meets the ground");
            let got = f.cast(o, d, 0.0, 30.0).expect("the caster meets it too");
            assert!((got - want).abs() < 1e-3, "{o:?} {d:?}: {got} vs {want}");
        }
    }

    #[test]
    fn odd_rays_end_at_once() {
        let mut h = vec![0.0; 100 * 100];
        for v in h.iter_mut().take(100 * 50) {
            *v = f64::NAN;
        }
        let f = HeightField::new(h, 100, 100, [-5.0, -5.0], 0.1).unwrap();
        let start = std::time::Instant::now();
        let down = [0.0, 0.0, -1.0];
        assert_eq!(f.cast([0.0, -3.0, 1.0], down, 0.0, f64::INFINITY), None);
        assert_eq!(
            f.cast([0.0, 3.0, 5.0], [0.0, 0.0, 1.0], 0.0, f64::INFINITY),
            None
        );
        assert!(f.cast([0.0, 3.0, 1.0], down, 0.0, f64::INFINITY).is_some());
        assert_eq!(
            f.cast([f64::NAN, 0.0, 1.0], [1.0, 0.0, 0.0], 0.0, f64::INFINITY),
            None
        );
        assert_eq!(
            f.cast([f64::INFINITY, 0.0, 1.0], down, 0.0, f64::INFINITY),
            None
        );
        assert_eq!(f.cast([0.0, 3.0, 1.0], down, f64::NAN, 5.0), None);
        assert_eq!(f.cast([0.0, 3.0, 1.0], down, 0.0, f64::NAN), None);
        assert!(start.elapsed() < std::time::Duration::from_millis(100));
        assert!(HeightField::new(vec![], usize::MAX, 2, [0.0; 2], 0.1).is_err());
        assert_eq!(
            bilinear_height(&[0.0; 3], 2, 2, [0.0; 2], 1.0, 0.5, 0.5),
            None
        );
    }

    #[test]
    fn noise_has_the_asked_spread() {
        let mut g = Gaussian::new(7);
        let xs: Vec<f64> = (0..20_000).map(|_| g.next()).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }
}
