//! Loading and saving digital elevation models (docs/file-formats.md).
//!
//! * `.npy` (2-D float32/float64, NaN = unknown) with its geometry in a `.json`
//!   sidecar of the same stem: `{"resolution": 0.1, "origin": [x0, y0]}`.
//! * ESRI ASCII grid `.asc`, which carries its own cell size and origin;
//!   NODATA cells become NaN. Its first data row is the northernmost, so rows
//!   are flipped into Ridgeline's row-grows-with-y order.
//!
//! `--resolution` and `--origin` given on the command line override the file's own.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::npy::{NpyArray, NpyData, NpyError, read_npy, write_npy};
use crate::terrain::{Grid, GridError, GridGeometry};

#[derive(Debug, Error)]
pub enum DemError {
    #[error(transparent)]
    Npy(#[from] NpyError),
    #[error("{path}: cannot read: {cause}")]
    Read { path: String, cause: std::io::Error },
    #[error("{path}: cannot write: {cause}")]
    Write { path: String, cause: std::io::Error },
    #[error(
        "{npy}: its resolution and origin are unknown: write {sidecar} beside it \
         ({{\"resolution\": 0.1, \"origin\": [x0, y0]}}) or pass --resolution and --origin"
    )]
    NoGeometry { npy: String, sidecar: String },
    #[error("{path}: {what}")]
    Sidecar { path: String, what: String },
    #[error("{path}: line {line}: {what}")]
    Asc {
        path: String,
        line: usize,
        what: String,
    },
    #[error("{path}: line {line}, column {column}: {what}")]
    AscValue {
        path: String,
        line: usize,
        column: usize,
        what: String,
    },
    #[error("{path}: {cause}")]
    Geometry { path: String, cause: GridError },
    #[error("--{flag}: {cause}")]
    Flag {
        flag: &'static str,
        cause: GridError,
    },
    #[error(
        "{path}: cell (row {row}, col {col}) holds {value}; elevations must be metres within ±100 km, or NaN for unknown"
    )]
    NonFinite {
        path: String,
        row: usize,
        col: usize,
        value: f64,
    },
    #[error("{path}: unsupported DEM file type; use .npy (with a .json sidecar) or .asc")]
    Extension { path: String },
}

/// Geometry given on the command line, overriding what the file says.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GeometryOverride {
    /// Cell side (m).
    pub resolution_m: Option<f64>,
    /// World (x, y) of the outer corner of cell (0, 0) (m).
    pub origin_m: Option<[f64; 2]>,
}

/// The `.json` sidecar of a `.npy` DEM.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sidecar {
    /// Cell side (m).
    pub resolution: f64,
    /// World (x, y) of the outer corner of cell (0, 0) (m).
    pub origin: [f64; 2],
}

/// The sidecar path of a `.npy` file: same stem, `.json`.
pub fn sidecar_path(npy: &Path) -> PathBuf {
    npy.with_extension("json")
}

/// Load a DEM from `.npy` (+ sidecar) or `.asc`, applying command-line overrides.
pub fn load_dem(path: &Path, overrides: GeometryOverride) -> Result<Grid<f64>, DemError> {
    let p = path.display().to_string();
    // Bad flags are the flags' fault, not the file's.
    if let Some(r) = overrides.resolution_m {
        GridGeometry::new(1, 1, r, [0.0, 0.0]).map_err(|cause| DemError::Flag {
            flag: "resolution",
            cause,
        })?;
    }
    if let Some(o) = overrides.origin_m {
        GridGeometry::new(1, 1, 1.0, o).map_err(|cause| DemError::Flag {
            flag: "origin",
            cause,
        })?;
    }
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
    {
        Some(e) if e == "npy" => load_npy_dem(path, overrides),
        Some(e) if e == "asc" => load_asc_dem(path, overrides),
        _ => Err(DemError::Extension { path: p }),
    }
}

fn load_npy_dem(path: &Path, overrides: GeometryOverride) -> Result<Grid<f64>, DemError> {
    let p = path.display().to_string();
    let array = read_npy(path)?;
    if matches!(array.data, NpyData::I32(_)) {
        return Err(NpyError::Dtype {
            path: p,
            descr: "<i4".into(),
            ints: "; a DEM holds elevations in metres",
        }
        .into());
    }
    let side = sidecar_path(path);
    let from_file = if side.exists() {
        Some(read_sidecar(&side)?)
    } else {
        None
    };
    let resolution = overrides.resolution_m.or(from_file.map(|s| s.resolution));
    let origin = overrides.origin_m.or(from_file.map(|s| s.origin));
    let (Some(resolution), Some(origin)) = (resolution, origin) else {
        return Err(DemError::NoGeometry {
            npy: p,
            sidecar: side.display().to_string(),
        });
    };
    let geometry =
        GridGeometry::new(array.rows, array.cols, resolution, origin).map_err(|cause| {
            DemError::Geometry {
                path: p.clone(),
                cause,
            }
        })?;
    finite_or_nan(
        Grid::from_vec(geometry, array.to_f64()).expect("npy shape matches"),
        &p,
    )
}

fn read_sidecar(path: &Path) -> Result<Sidecar, DemError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|cause| DemError::Read {
        path: p.clone(),
        cause,
    })?;
    serde_json::from_str(&text).map_err(|e| DemError::Sidecar {
        path: p,
        what: format!("{e}; expected {{\"resolution\": <m>, \"origin\": [<x0 m>, <y0 m>]}}"),
    })
}

/// Heights beyond this magnitude (m) are not terrain but a unit or file error.
pub const MAX_ABS_ELEVATION_M: f64 = 1e5;

fn finite_or_nan(grid: Grid<f64>, path: &str) -> Result<Grid<f64>, DemError> {
    if let Some(i) = grid
        .data()
        .iter()
        .position(|v| v.abs() > MAX_ABS_ELEVATION_M)
    {
        let cell = grid.geometry().cell_at(i);
        return Err(DemError::NonFinite {
            path: path.to_string(),
            row: cell.row,
            col: cell.col,
            value: grid.data()[i],
        });
    }
    Ok(grid)
}

/// Read an ESRI ASCII grid. Header keys (any order, case-insensitive): `ncols`,
/// `nrows`, `xllcorner`|`xllcenter`, `yllcorner`|`yllcenter`, `cellsize`,
/// optional `nodata_value`. The header ends at the first line that is not
/// one of them: a word that is not a key is a misspelled key while the
/// header lacks one it needs, else the first data value. Data values are
/// finite numbers or the NODATA_value (the format's way to say missing; a
/// header's `NODATA_value nan`, as GDAL writes for float grids, makes `nan`
/// the marker); a bad one is named by its line and column.
fn load_asc_dem(path: &Path, overrides: GeometryOverride) -> Result<Grid<f64>, DemError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|cause| DemError::Read {
        path: p.clone(),
        cause,
    })?;
    let asc_err = |line: usize, what: String| DemError::Asc {
        path: p.clone(),
        line,
        what,
    };
    // A UTF-8 byte-order mark, as some Windows tools write, is not part of the first key.
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    let mut header = std::collections::BTreeMap::<String, (f64, usize)>::new();
    let mut lines = text.lines().enumerate().peekable();
    while let Some((n, line)) = lines.peek().copied() {
        let mut words = line.split_whitespace();
        let Some(key) = words.next() else {
            lines.next();
            continue;
        };
        if !key.starts_with(|c: char| c.is_ascii_alphabetic()) {
            break;
        }
        let key = key.to_ascii_lowercase();
        let known = [
            "ncols",
            "nrows",
            "xllcorner",
            "xllcenter",
            "yllcorner",
            "yllcenter",
            "cellsize",
            "nodata_value",
        ];
        let complete = ["ncols", "nrows", "cellsize"]
            .iter()
            .all(|k| header.contains_key(*k))
            && ["xllcorner", "xllcenter"]
                .iter()
                .any(|k| header.contains_key(*k))
            && ["yllcorner", "yllcenter"]
                .iter()
                .any(|k| header.contains_key(*k));
        if !known.contains(&key.as_str()) && complete {
            // A word such as nan, inf or abc where the data begins.
            break;
        }
        if !known.contains(&key.as_str()) {
            return Err(asc_err(
                n + 1,
                format!("unknown header key '{key}' (known: {})", known.join(", ")),
            ));
        }
        let value: f64 = words
            .next()
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| asc_err(n + 1, format!("header key '{key}' needs a number")))?;
        if let Some(&(_, first)) = header.get(&key) {
            return Err(asc_err(
                n + 1,
                format!("header key '{key}' given twice (first on line {first})"),
            ));
        }
        header.insert(key, (value, n + 1));
        lines.next();
    }
    let need = |key: &str| {
        header
            .get(key)
            .map(|&(v, _)| v)
            .ok_or_else(|| asc_err(1, format!("header has no '{key}'")))
    };
    let count = |key: &str| -> Result<usize, DemError> {
        let v = need(key)?;
        if v >= 1.0 && v.fract() == 0.0 && v < 1e9 {
            Ok(v as usize)
        } else {
            Err(asc_err(
                header[key].1,
                format!("'{key}' must be a positive integer, not {v}"),
            ))
        }
    };
    let cols = count("ncols")?;
    let rows = count("nrows")?;
    let cellsize = need("cellsize")?;
    let corner = |corner_key: &str, center_key: &str| -> Result<f64, DemError> {
        match (header.get(corner_key), header.get(center_key)) {
            (Some(&(v, _)), None) => Ok(v),
            (None, Some(&(v, _))) => Ok(v - cellsize / 2.0),
            (Some(_), Some(&(_, line))) => Err(asc_err(
                line,
                format!("both '{corner_key}' and '{center_key}' given"),
            )),
            (None, None) => Err(asc_err(
                1,
                format!("header has neither '{corner_key}' nor '{center_key}'"),
            )),
        }
    };
    let origin = [
        corner("xllcorner", "xllcenter")?,
        corner("yllcorner", "yllcenter")?,
    ];
    let nodata = header.get("nodata_value").map(|&(v, _)| v);
    // Every value takes at least two bytes ("0 "): a header that promises
    // more than the file can hold is refused before anything is allocated.
    let cells = rows.checked_mul(cols).filter(|&n| n <= text.len() / 2 + 1).ok_or_else(|| {
        asc_err(
            1,
            format!("header promises nrows × ncols = {rows} × {cols} values, more than the file's {} bytes can hold", text.len()),
        )
    })?;
    let is_nodata = |v: f64| nodata.is_some_and(|m| v == m || (v.is_nan() && m.is_nan()));
    let mut values = vec![f64::NAN; cells];
    let mut read = 0usize;
    for (n, line) in lines {
        for word in line.split_whitespace() {
            let value_err = |what: String| {
                // The word is a slice of the line: its character column.
                let at = word.as_ptr() as usize - line.as_ptr() as usize;
                DemError::AscValue {
                    path: p.clone(),
                    line: n + 1,
                    column: line[..at].chars().count() + 1,
                    what,
                }
            };
            let v: f64 = word
                .parse()
                .map_err(|_| value_err(format!("'{word}' is not a number")))?;
            if !v.is_finite() && !is_nodata(v) {
                return Err(value_err(format!(
                    "'{word}' is not a finite number: an ESRI ASCII grid marks a missing cell \
                     with the value its header's NODATA_value names, {}",
                    match nodata {
                        Some(m) => format!("here {m}"),
                        None => "and this header has none: add one (say NODATA_value -9999) \
                                 and write that value in the cell"
                            .to_string(),
                    }
                )));
            }
            if read >= rows * cols {
                return Err(value_err(format!(
                    "more than nrows × ncols = {} values",
                    rows * cols
                )));
            }
            // File row 0 is the north edge; Ridgeline's row 0 is the south edge.
            let (file_row, col) = (read / cols, read % cols);
            let row = rows - 1 - file_row;
            values[row * cols + col] = if is_nodata(v) { f64::NAN } else { v };
            read += 1;
        }
    }
    if read < rows * cols {
        return Err(asc_err(
            text.lines().count(),
            format!(
                "file is truncated: {read} of nrows × ncols = {} values",
                rows * cols
            ),
        ));
    }
    let geometry = GridGeometry::new(
        rows,
        cols,
        overrides.resolution_m.unwrap_or(cellsize),
        overrides.origin_m.unwrap_or(origin),
    )
    .map_err(|cause| DemError::Geometry {
        path: p.clone(),
        cause,
    })?;
    finite_or_nan(Grid::from_vec(geometry, values).expect("sized above"), &p)
}

/// Write a grid of f64 as float32 or float64 `.npy` with its `.json` sidecar.
pub fn save_grid_npy(path: &Path, grid: &Grid<f64>, as_f32: bool) -> Result<(), DemError> {
    let data = if as_f32 {
        NpyData::F32(grid.data().iter().map(|&v| v as f32).collect())
    } else {
        NpyData::F64(grid.data().to_vec())
    };
    save_npy_with_sidecar(path, grid.geometry(), data)
}

/// Write an int32 grid (for example feature states) as `.npy` with its sidecar.
pub fn save_grid_npy_i32(path: &Path, grid: &Grid<i32>) -> Result<(), DemError> {
    save_npy_with_sidecar(path, grid.geometry(), NpyData::I32(grid.data().to_vec()))
}

fn save_npy_with_sidecar(
    path: &Path,
    geometry: &GridGeometry,
    data: NpyData,
) -> Result<(), DemError> {
    write_npy(
        path,
        &NpyArray {
            rows: geometry.rows(),
            cols: geometry.cols(),
            data,
        },
    )?;
    let side = sidecar_path(path);
    let sidecar = Sidecar {
        resolution: geometry.resolution_m(),
        origin: geometry.origin_m(),
    };
    super::write_json(&side, &sidecar).map_err(|cause| DemError::Write {
        path: side.display().to_string(),
        cause,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::Cell;

    fn dem() -> Grid<f64> {
        let g = GridGeometry::new(2, 3, 0.25, [5.0, -1.0]).unwrap();
        Grid::from_vec(g, vec![0.0, 0.5, f64::NAN, 1.0, 1.25, 2.0]).unwrap()
    }

    #[test]
    fn npy_with_sidecar_round_trips_and_flags_override() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dem.npy");
        save_grid_npy(&path, &dem(), false).unwrap();
        let back = load_dem(&path, GeometryOverride::default()).unwrap();
        assert_eq!(back.geometry(), dem().geometry());
        assert!(back.data()[2].is_nan());
        assert_eq!(back.data()[5], 2.0);

        let o = GeometryOverride {
            resolution_m: Some(1.0),
            origin_m: Some([0.0, 0.0]),
        };
        let back = load_dem(&path, o).unwrap();
        assert_eq!(back.geometry().resolution_m(), 1.0);
        assert_eq!(back.geometry().origin_m(), [0.0, 0.0]);

        // f32 keeps NaN and the values that f32 holds exactly.
        save_grid_npy(&path, &dem(), true).unwrap();
        assert_eq!(load_dem(&path, o).unwrap().data()[4], 1.25);
    }

    #[test]
    fn missing_sidecar_or_bad_sidecar_is_explained() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dem.npy");
        save_grid_npy(&path, &dem(), false).unwrap();
        std::fs::remove_file(sidecar_path(&path)).unwrap();
        let err = load_dem(&path, GeometryOverride::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("dem.json") && err.contains("--resolution"),
            "{err}"
        );
        let only_res = GeometryOverride {
            resolution_m: Some(0.1),
            origin_m: None,
        };
        assert!(load_dem(&path, only_res).is_err());

        std::fs::write(
            sidecar_path(&path),
            r#"{"resolution": 0.1, "orgin": [0, 0]}"#,
        )
        .unwrap();
        let err = load_dem(&path, GeometryOverride::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("orgin") && err.contains("dem.json"), "{err}");
        std::fs::write(
            sidecar_path(&path),
            r#"{"resolution": -0.1, "origin": [0, 0]}"#,
        )
        .unwrap();
        let err = load_dem(&path, GeometryOverride::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("resolution -0.1"), "{err}");

        let err = load_dem(&dir.path().join("none.npy"), GeometryOverride::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("none.npy") && err.contains("cannot read"),
            "{err}"
        );
        let err = load_dem(&dir.path().join("dem.tif"), GeometryOverride::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("dem.tif"), "{err}");
    }

    #[test]
    fn infinite_elevation_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dem.npy");
        let mut d = dem();
        d[Cell::new(1, 0)] = f64::INFINITY;
        save_grid_npy(&path, &d, false).unwrap();
        let err = load_dem(&path, GeometryOverride::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("row 1, col 0"), "{err}");
    }

    #[test]
    fn asc_reads_with_nodata_and_north_row_first() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.asc");
        std::fs::write(
            &path,
            "ncols 3\nNROWS 2\nxllcenter 10.5\nyllcorner 20\ncellsize 1\nNODATA_value -9999\n\
             1 2 3\n4 -9999 6\n",
        )
        .unwrap();
        let g = load_dem(&path, GeometryOverride::default()).unwrap();
        assert_eq!(g.geometry().origin_m(), [10.0, 20.0]);
        // The last file line is the south row, Ridgeline's row 0.
        assert_eq!(g.row(0)[0], 4.0);
        assert!(g.row(0)[1].is_nan());
        assert_eq!(g.row(1), &[1.0, 2.0, 3.0]);
        assert_eq!(g.at_world(12.5, 21.5), Some(&3.0));

        std::fs::write(
            &path,
            "ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n4 5\n",
        )
        .unwrap();
        let err = load_dem(&path, GeometryOverride::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("truncated") && err.contains("5 of"), "{err}");
        std::fs::write(
            &path,
            "ncols 3\nnrows 1\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 x 3\n",
        )
        .unwrap();
        let err = load_dem(&path, GeometryOverride::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("line 6, column 3") && err.contains("'x'"),
            "{err}"
        );
        std::fs::write(&path, "ncols 3\nnrows 1\nyllcorner 0\ncellsize 1\n1 2 3\n").unwrap();
        let err = load_dem(&path, GeometryOverride::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("xllcorner"), "{err}");
    }

    /// Words that are not numbers where the data begins (the first value
    /// of a row or any other) are named by line and column, not taken for
    /// header keys; non-finite values are refused, the format's
    /// NODATA_value being the way to say missing.
    #[test]
    fn asc_bad_values_are_named_by_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.asc");
        let header = "ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n";
        let load = |text: &str| {
            std::fs::write(&path, text).unwrap();
            load_dem(&path, GeometryOverride::default())
        };
        for (data, word, line, column) in [
            ("nan 2 3\n4 5 6\n", "nan", 6, 1),
            ("1 2 3\n4  inf 6\n", "inf", 7, 4),
            ("1 2 3\nabc 5 6\n", "abc", 7, 1),
            ("abc 2 3\n4 5 6\n", "abc", 6, 1),
            ("1 2 -Infinity\n4 5 6\n", "-Infinity", 6, 5),
        ] {
            let err = load(&format!("{header}{data}")).unwrap_err().to_string();
            assert!(
                err.contains(&format!("line {line}, column {column}: '{word}'")),
                "{data:?}: {err}"
            );
            assert!(!err.contains("header key"), "{err}");
            if word != "abc" {
                assert!(
                    err.contains("not a finite number") && err.contains("NODATA_value"),
                    "{err}"
                );
            }
        }
        // With `NODATA_value nan` in the header, nan is the missing-cell marker.
        let g = load(&format!("{header}NODATA_value nan\nnan 2 3\n4 5 NaN\n")).unwrap();
        assert!(g.row(1)[0].is_nan() && g.row(0)[2].is_nan());
        assert_eq!(g.row(1)[1], 2.0);
        // A marker other than nan leaves nan refused.
        let err = load(&format!("{header}NODATA_value -9999\nnan 2 3\n4 5 6\n"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("line 7, column 1") && err.contains("here -9999"),
            "{err}"
        );
        // A misspelled key while the header is incomplete is still named as a key.
        let err = load("ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncelsize 1\n1 2 3\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("line 5") && err.contains("unknown header key 'celsize'"),
            "{err}"
        );
    }
}
