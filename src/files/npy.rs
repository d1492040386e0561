//! NumPy `.npy` files (format versions 1–3), 2-D arrays of float32, float64 or int32.
//!
//! Only what Ridgeline exchanges with people is supported; anything else is an
//! error that says what was found and what is accepted.

use std::io::Write;
use std::path::Path;

use thiserror::Error;

const MAGIC: &[u8; 6] = b"\x93NUMPY";

#[derive(Debug, Error)]
pub enum NpyError {
    #[error("{path}: cannot read: {cause}")]
    Read { path: String, cause: std::io::Error },
    #[error("{path}: cannot write: {cause}")]
    Write { path: String, cause: std::io::Error },
    #[error("{path}: not a .npy file (the first bytes are not \\x93NUMPY)")]
    NotNpy { path: String },
    #[error("{path}: .npy format version {major}.{minor} is not supported (1.0, 2.0 and 3.0 are)")]
    Version { path: String, major: u8, minor: u8 },
    #[error("{path}: file is truncated: {what}")]
    Truncated { path: String, what: String },
    #[error("{path}: bad .npy header: {what} (header: {header})")]
    Header {
        path: String,
        what: String,
        header: String,
    },
    #[error(
        "{path}: dtype '{descr}' is not supported; save the array as float32 ('<f4') or float64 ('<f8'){ints}"
    )]
    Dtype {
        path: String,
        descr: String,
        ints: &'static str,
    },
    #[error("{path}: array has shape {shape:?}; a 2-D array (rows, cols) is needed, rows along y")]
    NotTwoD { path: String, shape: Vec<usize> },
}

/// The element types Ridgeline reads and writes.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyData {
    F32(Vec<f32>),
    F64(Vec<f64>),
    I32(Vec<i32>),
}

/// A 2-D array in C (row-major) order, as read from or written to a `.npy` file.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    pub rows: usize,
    pub cols: usize,
    pub data: NpyData,
}

impl NpyArray {
    /// The values as f64 (int32 converted exactly).
    pub fn to_f64(&self) -> Vec<f64> {
        match &self.data {
            NpyData::F32(v) => v.iter().map(|&x| f64::from(x)).collect(),
            NpyData::F64(v) => v.clone(),
            NpyData::I32(v) => v.iter().map(|&x| f64::from(x)).collect(),
        }
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    F32,
    F64,
    I32,
}

impl Kind {
    fn size(self) -> usize {
        match self {
            Kind::F32 | Kind::I32 => 4,
            Kind::F64 => 8,
        }
    }
}

/// Read a 2-D `.npy` file. Fortran-ordered files are transposed into row-major order.
pub fn read_npy(path: &Path) -> Result<NpyArray, NpyError> {
    let p = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|cause| NpyError::Read {
        path: p.clone(),
        cause,
    })?;
    parse_npy(&bytes, &p)
}

/// Parse the bytes of a `.npy` file; `path` only names the file in errors.
pub fn parse_npy(bytes: &[u8], path: &str) -> Result<NpyArray, NpyError> {
    let path = path.to_string();
    if bytes.len() < 8 || &bytes[..6] != MAGIC {
        if bytes.len() < 8 && MAGIC.starts_with(bytes) {
            return Err(NpyError::Truncated {
                path,
                what: format!("{} bytes, not even the 8-byte preamble", bytes.len()),
            });
        }
        return Err(NpyError::NotNpy { path });
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (header_len, header_start) = match major {
        1 => {
            if bytes.len() < 10 {
                return Err(NpyError::Truncated {
                    path,
                    what: "header length missing".into(),
                });
            }
            (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10)
        }
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(NpyError::Truncated {
                    path,
                    what: "header length missing".into(),
                });
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        _ => return Err(NpyError::Version { path, major, minor }),
    };
    let data_start = header_start + header_len;
    if bytes.len() < data_start {
        return Err(NpyError::Truncated {
            path,
            what: format!(
                "header says {header_len} bytes but the file ends after {}",
                bytes.len() - header_start
            ),
        });
    }
    let header = String::from_utf8_lossy(&bytes[header_start..data_start])
        .trim()
        .to_string();
    let header_err = |what: &str| NpyError::Header {
        path: path.clone(),
        what: what.to_string(),
        header: header.clone(),
    };
    let descr = dict_value(&header, "descr").ok_or_else(|| header_err("no 'descr' key"))?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"').to_string();
    let fortran = match dict_value(&header, "fortran_order").map(str::trim) {
        Some("False") => false,
        Some("True") => true,
        _ => return Err(header_err("'fortran_order' must be True or False")),
    };
    let shape_text = dict_value(&header, "shape").ok_or_else(|| header_err("no 'shape' key"))?;
    let shape =
        parse_shape(shape_text).ok_or_else(|| header_err("'shape' is not a tuple of integers"))?;

    let (kind, little) = match descr.as_str() {
        "<f4" => (Kind::F32, true),
        ">f4" => (Kind::F32, false),
        "<f8" => (Kind::F64, true),
        ">f8" => (Kind::F64, false),
        "<i4" => (Kind::I32, true),
        ">i4" => (Kind::I32, false),
        _ => {
            return Err(NpyError::Dtype {
                path,
                descr,
                ints: " (int32 '<i4' is read for state maps)",
            });
        }
    };
    if shape.len() != 2 {
        return Err(NpyError::NotTwoD { path, shape });
    }
    let (rows, cols) = (shape[0], shape[1]);
    let count = rows
        .checked_mul(cols)
        .ok_or_else(|| header_err("shape overflows"))?;
    let need = count
        .checked_mul(kind.size())
        .ok_or_else(|| header_err("shape overflows"))?;
    let body = &bytes[data_start..];
    if body.len() < need {
        return Err(NpyError::Truncated {
            path,
            what: format!(
                "shape ({rows}, {cols}) of '{descr}' needs {need} data bytes, the file has {}",
                body.len()
            ),
        });
    }
    if body.len() > need {
        return Err(header_err(&format!(
            "{} bytes follow the data of shape ({rows}, {cols}); the header does not describe this file",
            body.len() - need
        )));
    }
    // Fortran order stores column after column: element (r, c) is at c·rows + r.
    let source_index = |i: usize| {
        if fortran {
            let (r, c) = (i / cols, i % cols);
            c * rows + r
        } else {
            i
        }
    };
    let word = |i: usize| &body[source_index(i) * kind.size()..][..kind.size()];
    let data = match kind {
        Kind::F32 => NpyData::F32(
            (0..count)
                .map(|i| {
                    let b: [u8; 4] = word(i).try_into().expect("4-byte slice");
                    if little {
                        f32::from_le_bytes(b)
                    } else {
                        f32::from_be_bytes(b)
                    }
                })
                .collect(),
        ),
        Kind::F64 => NpyData::F64(
            (0..count)
                .map(|i| {
                    let b: [u8; 8] = word(i).try_into().expect("8-byte slice");
                    if little {
                        f64::from_le_bytes(b)
                    } else {
                        f64::from_be_bytes(b)
                    }
                })
                .collect(),
        ),
        Kind::I32 => NpyData::I32(
            (0..count)
                .map(|i| {
                    let b: [u8; 4] = word(i).try_into().expect("4-byte slice");
                    if little {
                        i32::from_le_bytes(b)
                    } else {
                        i32::from_be_bytes(b)
                    }
                })
                .collect(),
        ),
    };
    Ok(NpyArray { rows, cols, data })
}

/// The text of `key`'s value in a Python dict literal like
/// `{'descr': '<f4', 'fortran_order': False, 'shape': (3, 4), }`.
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let quoted = [format!("'{key}'"), format!("\"{key}\"")];
    let at = quoted
        .iter()
        .find_map(|q| header.find(q.as_str()).map(|i| i + q.len()))?;
    let rest = header[at..].trim_start().strip_prefix(':')?.trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')')? + 1
    } else {
        rest.find([',', '}']).unwrap_or(rest.len())
    };
    Some(rest[..end].trim())
}

fn parse_shape(text: &str) -> Option<Vec<usize>> {
    let inner = text.strip_prefix('(')?.strip_suffix(')')?;
    inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().ok())
        .collect()
}

/// The magic, version and header of a version 1.0 `.npy` file of this
/// dtype and shape, in a buffer with room for `data_bytes` more.
fn npy_header(descr: &str, shape: &[usize], data_bytes: usize) -> Vec<u8> {
    npy_header_of_length(descr, shape, 0, data_bytes)
}

/// [`npy_header`] padded to at least `min_len` bytes (a multiple of 64):
/// the room a header rewritten with a larger shape later needs.
fn npy_header_of_length(
    descr: &str,
    shape: &[usize],
    min_len: usize,
    data_bytes: usize,
) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    // Pad so that the data starts on a 64-byte boundary; the header ends in '\n'.
    let unpadded = MAGIC.len() + 2 + 2 + header.len() + 1;
    let total = unpadded.next_multiple_of(64).max(min_len);
    header.push_str(&" ".repeat(total - unpadded));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data_bytes);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out
}

/// A float32 `.npy` of shape (n, item...) written one item at a time,
/// without knowing n before the end: the header goes first with room for
/// any n and is rewritten with the count by [`Self::finish`]. The file is
/// an [`super::AtomicFile`]: `path` is replaced only when finished, and an
/// interrupted or failed write leaves it as it was.
#[derive(Debug)]
pub struct NpyF32Stream {
    file: std::io::BufWriter<super::AtomicFile>,
    path: String,
    item: Vec<usize>,
    header_len: usize,
    items: u64,
}

impl NpyF32Stream {
    pub fn create(path: &Path, item: &[usize]) -> Result<Self, NpyError> {
        let p = path.display().to_string();
        let fail = |cause| NpyError::Write {
            path: p.clone(),
            cause,
        };
        let file = super::AtomicFile::create(path).map_err(fail)?;
        let mut file = std::io::BufWriter::with_capacity(1 << 20, file);
        let header = Self::header(item, u64::MAX, 0);
        file.write_all(&header).map_err(fail)?;
        Ok(Self {
            file,
            path: p,
            item: item.to_vec(),
            header_len: header.len(),
            items: 0,
        })
    }

    fn header(item: &[usize], items: u64, min_len: usize) -> Vec<u8> {
        let mut shape = vec![usize::try_from(items).unwrap_or(usize::MAX)];
        shape.extend_from_slice(item);
        npy_header_of_length("<f4", &shape, min_len, 0)
    }

    /// Append one item: its values in C order, as many as its shape holds.
    pub fn push(&mut self, values: &[f32]) -> Result<(), NpyError> {
        let fail = |cause| NpyError::Write {
            path: self.path.clone(),
            cause,
        };
        let expected: usize = self.item.iter().product();
        if values.len() != expected {
            return Err(fail(std::io::Error::other(format!(
                "an item of {} values, not the {expected} of shape {:?}",
                values.len(),
                self.item
            ))));
        }
        for v in values {
            self.file.write_all(&v.to_le_bytes()).map_err(fail)?;
        }
        self.items += 1;
        Ok(())
    }

    pub fn items(&self) -> u64 {
        self.items
    }

    /// Write the count into the header and replace `path` with the file.
    pub fn finish(self) -> Result<u64, NpyError> {
        let fail = |cause| NpyError::Write {
            path: self.path.clone(),
            cause,
        };
        let header = Self::header(&self.item, self.items, self.header_len);
        debug_assert_eq!(header.len(), self.header_len);
        let mut file = self.file.into_inner().map_err(|e| fail(e.into_error()))?;
        use std::io::Seek;
        file.file()
            .and_then(|f| f.seek(std::io::SeekFrom::Start(0)))
            .and_then(|_| file.write_all(&header))
            .map_err(fail)?;
        file.commit().map_err(fail)?;
        Ok(self.items)
    }
}

/// An n-dimensional float32 array as a `.npy` file (C order): for arrays
/// that are not grids, such as LiDAR frames of shape (frames, rows, cols, 3).
pub fn encode_npy_f32(shape: &[usize], data: &[f32]) -> Vec<u8> {
    debug_assert_eq!(shape.iter().product::<usize>(), data.len());
    let mut out = npy_header("<f4", shape, data.len() * 4);
    data.iter()
        .for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
    out
}

/// Encode a 2-D array as a version 1.0 `.npy` file (little-endian, C order).
pub fn encode_npy(array: &NpyArray) -> Vec<u8> {
    let (descr, size) = match array.data {
        NpyData::F32(_) => ("<f4", 4),
        NpyData::F64(_) => ("<f8", 8),
        NpyData::I32(_) => ("<i4", 4),
    };
    let mut out = npy_header(
        descr,
        &[array.rows, array.cols],
        array.rows * array.cols * size,
    );
    match &array.data {
        NpyData::F32(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        NpyData::F64(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        NpyData::I32(v) => v
            .iter()
            .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
    }
    out
}

/// Write a 2-D array to a `.npy` file.
pub fn write_npy(path: &Path, array: &NpyArray) -> Result<(), NpyError> {
    let bytes = encode_npy(array);
    super::write_atomically(path, &bytes).map_err(|cause| NpyError::Write {
        path: path.display().to_string(),
        cause,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn array_f32() -> NpyArray {
        NpyArray {
            rows: 2,
            cols: 3,
            data: NpyData::F32(vec![0.0, 1.5, f32::NAN, -2.0, 4.0, 5.0]),
        }
    }

    #[test]
    fn round_trip_all_dtypes() {
        for array in [
            NpyArray {
                rows: 2,
                cols: 3,
                data: NpyData::F64(vec![0.0, 1.5, 2.25, -2.0, 4.0, 1e300]),
            },
            NpyArray {
                rows: 3,
                cols: 1,
                data: NpyData::I32(vec![-1, 7, i32::MAX]),
            },
        ] {
            let bytes = encode_npy(&array);
            assert_eq!(bytes.iter().position(|&b| b == b'\n').unwrap() % 64, 63);
            assert_eq!(parse_npy(&bytes, "x.npy").unwrap(), array);
        }
        let back = parse_npy(&encode_npy(&array_f32()), "x.npy").unwrap();
        assert_eq!((back.rows, back.cols), (2, 3));
        let v = back.to_f64();
        assert!(v[2].is_nan());
        assert_eq!(v[1], 1.5);
    }

    /// Bytes exactly as `numpy.save` writes `np.arange(6, dtype='<f8').reshape(2, 3)`
    /// in Fortran order (`np.asfortranarray`), built by hand from the format spec.
    #[test]
    fn reads_fortran_order_and_big_endian() {
        let mut header = "{'descr': '>f8', 'fortran_order': True, 'shape': (2, 3), }".to_string();
        while !(10 + header.len() + 1).is_multiple_of(64) {
            header.push(' ');
        }
        header.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        // Column-major storage of [[0,1,2],[3,4,5]] is 0,3,1,4,2,5.
        for v in [0.0f64, 3.0, 1.0, 4.0, 2.0, 5.0] {
            bytes.extend_from_slice(&v.to_be_bytes());
        }
        let a = parse_npy(&bytes, "f.npy").unwrap();
        assert_eq!(a.to_f64(), vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }

    fn replace_same_length(bytes: &[u8], from: &[u8], to: &[u8]) -> Vec<u8> {
        let at = bytes.windows(from.len()).position(|w| w == from).unwrap();
        let mut out = bytes.to_vec();
        out[at..at + to.len()].copy_from_slice(to);
        out
    }

    #[test]
    fn a_stream_writes_items_one_by_one_and_replaces_the_file_when_finished() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("xyz.npy");
        std::fs::write(&path, b"the old file").unwrap();
        let mut s = NpyF32Stream::create(&path, &[2, 3]).unwrap();
        // The temporaries beside it (`.xyz.npy.<pid>-<n>.tmp`).
        let temporaries = || {
            std::fs::read_dir(dir.path())
                .unwrap()
                .filter(|e| {
                    let name = e.as_ref().unwrap().file_name();
                    let name = name.to_string_lossy();
                    name.starts_with(".xyz.npy.") && name.ends_with(".tmp")
                })
                .count()
        };
        assert_eq!(temporaries(), 1);
        for k in 0..3 {
            let item: Vec<f32> = (0..6).map(|i| (10 * k + i) as f32).collect();
            s.push(&item).unwrap();
        }
        assert_eq!(s.items(), 3);
        // An item of the wrong size is refused.
        assert!(s.push(&[1.0; 5]).is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"the old file");
        assert_eq!(s.finish().unwrap(), 3);
        assert_eq!(temporaries(), 0);
        let bytes = std::fs::read(&path).unwrap();
        let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize + 10;
        // Room for a count of 20 digits, as written first.
        assert_eq!(len, 128);
        let text = std::str::from_utf8(&bytes[10..len]).unwrap();
        assert!(
            text.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (3, 2, 3), }"),
            "{text}"
        );
        assert!(text.ends_with(" \n"), "{text:?}");
        let values: Vec<f32> = bytes[len..]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        let expected: Vec<f32> = (0..3)
            .flat_map(|k| (0..6).map(move |i| (10 * k + i) as f32))
            .collect();
        assert_eq!(values, expected);
        // Dropped unfinished: the temporary file goes, the old file stays.
        let s = NpyF32Stream::create(&path, &[1]).unwrap();
        drop(s);
        assert_eq!(temporaries(), 0);
        assert_eq!(std::fs::read(&path).unwrap(), bytes);
    }

    #[test]
    fn bad_files_name_the_problem() {
        let good = encode_npy(&array_f32());
        let err = parse_npy(&good[..good.len() - 3], "dem.npy")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("dem.npy") && err.contains("truncated"),
            "{err}"
        );
        let err = parse_npy(&good[..5], "dem.npy").unwrap_err().to_string();
        assert!(err.contains("truncated"), "{err}");
        let err = parse_npy(b"PK\x03\x04 zip file", "dem.npy")
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a .npy"), "{err}");
        let mut extra = good.clone();
        extra.push(0);
        assert!(parse_npy(&extra, "dem.npy").is_err());

        let text = replace_same_length(&good, b"<f4", b"<u2");
        let err = parse_npy(&text, "dem.npy").unwrap_err().to_string();
        assert!(err.contains("'<u2'") && err.contains("float32"), "{err}");

        let text = replace_same_length(&good, b"(2, 3), ", b"(6,),   ");
        let err = parse_npy(&text, "dem.npy").unwrap_err().to_string();
        assert!(err.contains("[6]") && err.contains("2-D"), "{err}");
        let mut v9 = good.clone();
        v9[6] = 9;
        assert!(matches!(
            parse_npy(&v9, "dem.npy"),
            Err(NpyError::Version { major: 9, .. })
        ));
    }
}
