//! A reader for MATLAB 5 MAT-files (uncompressed; little- or big-endian), enough for the
//! Victoria Park `aa3_*.mat` files and Bailey's simulator maps.
//!
//! Written with nom rather than with the `matfile` crate (0.5): that crate rejects every
//! `int32`-class variable (it maps the class to `uint32` and then refuses `miINT32`
//! storage) and doubles that MATLAB stored as `miINT8`, prints from library code, and its
//! errors carry no message. The format (MathWorks, "MAT-File Format", 2019) is small:
//! a 128-byte header (text, subsystem offset, version 0x0100, endian indicator `IM`),
//! then data elements, each an 8-byte tag (type, byte count) or a 4-byte "small data
//! element" tag (count in the upper 16 bits) followed by data padded to 8 bytes.
//! A variable is an `miMATRIX` element holding array flags (class), dimensions, name and
//! the real part, stored in any numeric type (MATLAB stores integer-valued doubles as
//! `miINT32` etc., as in `aa3_dr.mat`'s `time`).
//!
//! Supported: 2-D real numeric variables of every class (double, single, int8…uint64;
//! logical as uint8). Rejected with a message: compressed elements (`miCOMPRESSED`,
//! MATLAB 7's default: re-save with `-v6`), MAT 7.3 (HDF5) files, complex, sparse, cell,
//! struct, object and char variables, and N-D arrays.

use std::path::Path;

use nom::bytes::complete::take;
use nom::number::complete::u32 as nom_u32;
use nom::number::Endianness;
use nom::IResult;
use serde::Serialize;

use super::{detect_frame, DataError, GpsFix, LaserFrame, Odometry};
use crate::detect::BEAMS;

/// Size of the MAT 5 header.
const HEADER_BYTES: usize = 128;

/// Data types of data elements (MAT-File Format, Table 1-1).
mod mi {
    pub const INT8: u32 = 1;
    pub const UINT8: u32 = 2;
    pub const INT16: u32 = 3;
    pub const UINT16: u32 = 4;
    pub const INT32: u32 = 5;
    pub const UINT32: u32 = 6;
    pub const SINGLE: u32 = 7;
    pub const DOUBLE: u32 = 9;
    pub const INT64: u32 = 12;
    pub const UINT64: u32 = 13;
    pub const MATRIX: u32 = 14;
    pub const COMPRESSED: u32 = 15;
}

/// Bit of the array flags marking a complex array.
const FLAG_COMPLEX: u32 = 0x0800;

/// The MATLAB class of a variable (the array-flags class byte).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MatClass {
    Cell,
    Struct,
    Object,
    Char,
    Sparse,
    Double,
    Single,
    Int8,
    UInt8,
    Int16,
    UInt16,
    Int32,
    UInt32,
    Int64,
    UInt64,
    /// Function handles, opaque objects and codes this reader does not know.
    Other(u8),
}

impl MatClass {
    fn from_code(code: u8) -> MatClass {
        match code {
            1 => MatClass::Cell,
            2 => MatClass::Struct,
            3 => MatClass::Object,
            4 => MatClass::Char,
            5 => MatClass::Sparse,
            6 => MatClass::Double,
            7 => MatClass::Single,
            8 => MatClass::Int8,
            9 => MatClass::UInt8,
            10 => MatClass::Int16,
            11 => MatClass::UInt16,
            12 => MatClass::Int32,
            13 => MatClass::UInt32,
            14 => MatClass::Int64,
            15 => MatClass::UInt64,
            other => MatClass::Other(other),
        }
    }

    /// Whether this reader can return the variable as a [`NumericArray`].
    pub fn is_numeric(self) -> bool {
        !matches!(
            self,
            MatClass::Cell
                | MatClass::Struct
                | MatClass::Object
                | MatClass::Char
                | MatClass::Sparse
                | MatClass::Other(_)
        )
    }

    /// MATLAB's name of the class.
    pub fn name(self) -> String {
        match self {
            MatClass::Cell => "cell".into(),
            MatClass::Struct => "struct".into(),
            MatClass::Object => "object".into(),
            MatClass::Char => "char".into(),
            MatClass::Sparse => "sparse".into(),
            MatClass::Double => "double".into(),
            MatClass::Single => "single".into(),
            MatClass::Int8 => "int8".into(),
            MatClass::UInt8 => "uint8".into(),
            MatClass::Int16 => "int16".into(),
            MatClass::UInt16 => "uint16".into(),
            MatClass::Int32 => "int32".into(),
            MatClass::UInt32 => "uint32".into(),
            MatClass::Int64 => "int64".into(),
            MatClass::UInt64 => "uint64".into(),
            MatClass::Other(code) => format!("class {code}"),
        }
    }
}

/// A variable as listed by [`list_variables`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct VariableInfo {
    pub name: String,
    pub class: MatClass,
    /// Dimensions (rows, columns, …).
    pub dims: Vec<usize>,
    pub complex: bool,
}

/// A real 2-D numeric variable converted to `f64`, column-major like MATLAB
/// (element (r, c) at `data[c·rows + r]`). 64-bit integers above 2⁵³ lose precision.
#[derive(Clone, Debug, PartialEq)]
pub struct NumericArray {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
    /// The variable's MATLAB class (its storage type may be narrower).
    pub class: MatClass,
}

impl NumericArray {
    /// Element (r, c), 0-based. Panics if out of range, like slice indexing.
    pub fn get(&self, r: usize, c: usize) -> f64 {
        self.data[c * self.rows + r]
    }

    /// Whether the array is N×1 or 1×N (including empty).
    pub fn is_vector(&self) -> bool {
        self.rows <= 1 || self.cols <= 1
    }
}

type Res<'a, T> = IResult<&'a [u8], T>;

/// One data element: its type, data (without padding) and the offset of its tag.
struct Element<'a> {
    ty: u32,
    data: &'a [u8],
    offset: usize,
}

struct Reader<'a> {
    file: &'a Path,
    bytes: &'a [u8],
    endian: Endianness,
}

/// Reads an element tag (normal or small format) and its data; returns the data and the
/// rest of the input after padding. `pad_tolerant` accepts a missing final padding.
fn element_tag(endian: Endianness, pad_tolerant: bool) -> impl Fn(&[u8]) -> Res<'_, (u32, &[u8])> {
    move |input: &[u8]| {
        let (i, first) = nom_u32(endian)(input)?;
        if first >> 16 != 0 {
            // Small data element: type in the low, byte count in the high 16 bits.
            let (ty, n) = (first & 0xFFFF, (first >> 16) as usize);
            let (i, data) = take(4usize)(i)?;
            if n > 4 {
                return Err(nom::Err::Failure(nom::error::Error::new(
                    input,
                    nom::error::ErrorKind::Verify,
                )));
            }
            return Ok((i, (ty, &data[..n])));
        }
        let (i, n) = nom_u32(endian)(i)?;
        let n = n as usize;
        let (i, data) = take(n)(i)?;
        let pad = (8 - n % 8) % 8;
        let pad = if pad_tolerant { pad.min(i.len()) } else { pad };
        let (i, _) = take(pad)(i)?;
        Ok((i, (first, data)))
    }
}

/// The parts of a matrix element before its data.
struct MatrixHead<'a> {
    info: VariableInfo,
    /// Remaining subelements (real part, …).
    rest: &'a [u8],
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8], file: &'a Path) -> Result<Self, DataError> {
        let err = |offset: usize, message: String| DataError::Mat {
            file: file.to_path_buf(),
            offset,
            message,
        };
        if bytes.len() < HEADER_BYTES {
            if bytes.starts_with(b"MATLAB") || bytes.len() < 6 {
                return Err(err(
                    bytes.len(),
                    format!(
                        "truncated header: a MAT 5 file starts with 128 header bytes, found {}",
                        bytes.len()
                    ),
                ));
            }
            return Err(err(
                0,
                "not a MAT 5 file (no `MATLAB 5.0 MAT-file` header)".into(),
            ));
        }
        if bytes.starts_with(b"MATLAB 7.3") {
            return Err(err(
                0,
                "MAT 7.3 (HDF5) files are not supported; re-save with `save(FILE, '-v6')`".into(),
            ));
        }
        let endian = match &bytes[126..128] {
            b"IM" => Endianness::Little,
            b"MI" => Endianness::Big,
            other => {
                let found = String::from_utf8_lossy(other).escape_debug().to_string();
                return Err(err(
                    126,
                    format!("not a MAT 5 file: endian indicator is `{found}`, expected `IM` or `MI`"),
                ));
            }
        };
        let version = match endian {
            Endianness::Big => u16::from_be_bytes([bytes[124], bytes[125]]),
            _ => u16::from_le_bytes([bytes[124], bytes[125]]),
        };
        if version != 0x0100 {
            return Err(err(
                124,
                format!("unsupported MAT-file version {version:#06x}, expected 0x0100"),
            ));
        }
        Ok(Reader { file, bytes, endian })
    }

    fn offset_of(&self, rest: &[u8]) -> usize {
        self.bytes.len() - rest.len()
    }

    fn err(&self, at: &[u8], message: impl Into<String>) -> DataError {
        DataError::Mat {
            file: self.file.to_path_buf(),
            offset: self.offset_of(at),
            message: message.into(),
        }
    }

    /// Reads the element at the start of `input` (an element inside `self.bytes`).
    fn element(&self, input: &'a [u8], top_level: bool) -> Result<(Element<'a>, &'a [u8]), DataError> {
        match element_tag(self.endian, top_level)(input) {
            Ok((rest, (ty, data))) => Ok((
                Element {
                    ty,
                    data,
                    offset: self.offset_of(input),
                },
                rest,
            )),
            Err(_) => {
                let declared = if input.len() >= 8 {
                    let b = [input[4], input[5], input[6], input[7]];
                    let n = match self.endian {
                        Endianness::Big => u32::from_be_bytes(b),
                        _ => u32::from_le_bytes(b),
                    };
                    format!(", declaring {n} data bytes")
                } else {
                    String::new()
                };
                Err(self.err(
                    input,
                    format!(
                        "truncated data element ({} bytes left in the file{declared})",
                        input.len()
                    ),
                ))
            }
        }
    }

    /// All top-level elements.
    fn top_level(&self) -> Result<Vec<Element<'a>>, DataError> {
        let mut out = Vec::new();
        let mut input = &self.bytes[HEADER_BYTES..];
        while !input.is_empty() {
            let (element, rest) = self.element(input, true)?;
            out.push(element);
            input = rest;
        }
        Ok(out)
    }

    fn u32_at(&self, data: &[u8], k: usize) -> u32 {
        let b = [data[4 * k], data[4 * k + 1], data[4 * k + 2], data[4 * k + 3]];
        match self.endian {
            Endianness::Big => u32::from_be_bytes(b),
            _ => u32::from_le_bytes(b),
        }
    }

    /// Parses the flags, dimensions and name of a matrix element.
    fn matrix_head(&self, matrix: &Element<'a>) -> Result<MatrixHead<'a>, DataError> {
        let at = matrix.data;
        let (flags, rest) = self.element(at, false)?;
        if flags.ty != mi::UINT32 || flags.data.len() != 8 {
            return Err(self.err(at, "malformed array flags (expected 8 bytes of miUINT32)"));
        }
        let word = self.u32_at(flags.data, 0);
        let class = MatClass::from_code((word & 0xFF) as u8);
        let complex = word & FLAG_COMPLEX != 0;
        if let MatClass::Other(_) = class {
            let info = VariableInfo {
                name: String::new(),
                class,
                dims: Vec::new(),
                complex,
            };
            return Ok(MatrixHead { info, rest: &[] });
        }
        let (dims_el, rest2) = self.element(rest, false)?;
        if dims_el.ty != mi::INT32 || dims_el.data.len() % 4 != 0 || dims_el.data.len() < 8 {
            return Err(self.err(
                rest,
                "malformed dimensions (expected at least two miINT32 values)",
            ));
        }
        let mut dims = Vec::with_capacity(dims_el.data.len() / 4);
        for k in 0..dims_el.data.len() / 4 {
            let d = self.u32_at(dims_el.data, k) as i32;
            if d < 0 {
                return Err(self.err(rest, format!("negative dimension {d}")));
            }
            dims.push(d as usize);
        }
        let (name_el, rest3) = self.element(rest2, false)?;
        if name_el.ty != mi::INT8 && name_el.ty != mi::UINT8 {
            return Err(self.err(rest2, "malformed array name (expected miINT8 text)"));
        }
        let name = String::from_utf8_lossy(name_el.data).into_owned();
        Ok(MatrixHead {
            info: VariableInfo {
                name,
                class,
                dims,
                complex,
            },
            rest: rest3,
        })
    }

    fn compressed_error(&self, element: &Element<'_>) -> DataError {
        DataError::Mat {
            file: self.file.to_path_buf(),
            offset: element.offset,
            message: "compressed variable (miCOMPRESSED, MATLAB 7's default) is not supported; \
                      re-save with `save(FILE, '-v6')`"
                .into(),
        }
    }

    fn variables(&self) -> Result<Vec<(VariableInfo, &'a [u8])>, DataError> {
        let mut out = Vec::new();
        for element in self.top_level()? {
            match element.ty {
                mi::MATRIX => {
                    let head = self.matrix_head(&element)?;
                    out.push((head.info, head.rest));
                }
                mi::COMPRESSED => return Err(self.compressed_error(&element)),
                other => {
                    return Err(DataError::Mat {
                        file: self.file.to_path_buf(),
                        offset: element.offset,
                        message: format!("unexpected top-level element of type {other} (expected miMATRIX)"),
                    })
                }
            }
        }
        Ok(out)
    }

    fn numeric(&self, name: &str) -> Result<NumericArray, DataError> {
        let vars = self.variables()?;
        let Some((info, rest)) = vars.iter().find(|(info, _)| info.name == name) else {
            let available = vars
                .iter()
                .map(|(v, _)| v.name.as_str())
                .collect::<Vec<_>>()
                .join(", ");
            return Err(DataError::MissingVariable {
                file: self.file.to_path_buf(),
                name: name.to_string(),
                available: if available.is_empty() {
                    "none".into()
                } else {
                    available
                },
            });
        };
        let var_err = |message: String| DataError::Variable {
            file: self.file.to_path_buf(),
            name: name.to_string(),
            message,
        };
        if !info.class.is_numeric() {
            return Err(var_err(format!(
                "is a {} array, expected a numeric array",
                info.class.name()
            )));
        }
        if info.complex {
            return Err(var_err("is complex, expected a real array".into()));
        }
        if info.dims.len() != 2 {
            return Err(var_err(format!("has {} dimensions, expected 2", info.dims.len())));
        }
        let (rows, cols) = (info.dims[0], info.dims[1]);
        let Some(count) = rows.checked_mul(cols) else {
            return Err(var_err(format!("{rows}×{cols} is too large")));
        };
        let (real, _) = self.element(rest, false)?;
        let size = match real.ty {
            mi::INT8 | mi::UINT8 => 1,
            mi::INT16 | mi::UINT16 => 2,
            mi::INT32 | mi::UINT32 | mi::SINGLE => 4,
            mi::DOUBLE | mi::INT64 | mi::UINT64 => 8,
            other => {
                return Err(DataError::Mat {
                    file: self.file.to_path_buf(),
                    offset: real.offset,
                    message: format!(
                        "variable `{name}`: data stored as type {other}, expected a numeric type"
                    ),
                })
            }
        };
        if real.data.len() != count.saturating_mul(size) {
            return Err(DataError::Mat {
                file: self.file.to_path_buf(),
                offset: real.offset,
                message: format!(
                    "variable `{name}`: {rows}×{cols} needs {count} values, the data holds {} bytes of {size}-byte values",
                    real.data.len()
                ),
            });
        }
        let data = convert(real.ty, real.data, self.endian);
        Ok(NumericArray {
            rows,
            cols,
            data,
            class: info.class,
        })
    }
}

/// Converts numeric storage to f64 (`data.len()` is a multiple of the type's size).
fn convert(ty: u32, data: &[u8], endian: Endianness) -> Vec<f64> {
    let big = matches!(endian, Endianness::Big);
    macro_rules! conv {
        ($t:ty, $n:expr) => {
            data.chunks_exact($n)
                .map(|c| {
                    let mut b = [0u8; $n];
                    b.copy_from_slice(c);
                    (if big {
                        <$t>::from_be_bytes(b)
                    } else {
                        <$t>::from_le_bytes(b)
                    }) as f64
                })
                .collect()
        };
    }
    match ty {
        mi::INT8 => data.iter().map(|&b| b as i8 as f64).collect(),
        mi::UINT8 => data.iter().map(|&b| b as f64).collect(),
        mi::INT16 => conv!(i16, 2),
        mi::UINT16 => conv!(u16, 2),
        mi::INT32 => conv!(i32, 4),
        mi::UINT32 => conv!(u32, 4),
        mi::SINGLE => conv!(f32, 4),
        mi::INT64 => conv!(i64, 8),
        mi::UINT64 => conv!(u64, 8),
        _ => conv!(f64, 8),
    }
}

pub(super) fn read_bytes(path: &Path) -> Result<Vec<u8>, DataError> {
    std::fs::read(path).map_err(|source| DataError::Io {
        file: path.to_path_buf(),
        source,
    })
}

/// Whether `path` should be read as a MAT-file: its name ends in `.mat` or it starts
/// with `MATLAB`.
pub fn is_mat_file(path: &Path) -> Result<bool, DataError> {
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mat")) {
        return Ok(true);
    }
    use std::io::Read;
    let mut head = [0u8; 6];
    let mut file = std::fs::File::open(path).map_err(|source| DataError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    let mut n = 0;
    while n < head.len() {
        match file.read(&mut head[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(source) => {
                return Err(DataError::Io {
                    file: path.to_path_buf(),
                    source,
                })
            }
        }
    }
    Ok(&head[..n] == b"MATLAB")
}

/// Lists the variables of a MAT-file held in memory (`file` names it in messages).
pub fn parse_variables(bytes: &[u8], file: &Path) -> Result<Vec<VariableInfo>, DataError> {
    let reader = Reader::new(bytes, file)?;
    Ok(reader.variables()?.into_iter().map(|(info, _)| info).collect())
}

/// Lists the variables of a MAT-file.
pub fn list_variables(path: &Path) -> Result<Vec<VariableInfo>, DataError> {
    parse_variables(&read_bytes(path)?, path)
}

/// Reads the real 2-D numeric variable `name` of a MAT-file held in memory.
pub fn parse_numeric(bytes: &[u8], file: &Path, name: &str) -> Result<NumericArray, DataError> {
    Reader::new(bytes, file)?.numeric(name)
}

/// Reads the real 2-D numeric variable `name` of a MAT-file.
pub fn read_numeric(path: &Path, name: &str) -> Result<NumericArray, DataError> {
    parse_numeric(&read_bytes(path)?, path, name)
}

fn variable_error(file: &Path, name: &str, message: String) -> DataError {
    DataError::Variable {
        file: file.to_path_buf(),
        name: name.to_string(),
        message,
    }
}

/// Reads vector `name` and checks its length (`None`: any) and that it is finite.
fn vector(reader: &Reader<'_>, name: &str, len: Option<usize>) -> Result<Vec<f64>, DataError> {
    let array = reader.numeric(name)?;
    if !array.is_vector() {
        return Err(variable_error(
            reader.file,
            name,
            format!("is {}×{}, expected a vector", array.rows, array.cols),
        ));
    }
    if let Some(len) = len {
        if array.data.len() != len {
            return Err(variable_error(
                reader.file,
                name,
                format!(
                    "has {} elements, expected {len} like the time vector",
                    array.data.len()
                ),
            ));
        }
    }
    if let Some(k) = array.data.iter().position(|v| !v.is_finite()) {
        return Err(variable_error(
            reader.file,
            name,
            format!("element {} is {}", k + 1, array.data[k]),
        ));
    }
    Ok(array.data)
}

/// Reads a time vector in milliseconds, checks it never decreases, returns seconds.
fn times_ms(reader: &Reader<'_>, name: &str) -> Result<Vec<f64>, DataError> {
    let mut t = vector(reader, name, None)?;
    if t.is_empty() {
        return Err(variable_error(reader.file, name, "is empty".into()));
    }
    if let Some(k) = t.windows(2).position(|w| w[1] < w[0]) {
        return Err(variable_error(
            reader.file,
            name,
            format!(
                "element {} ({} ms) is earlier than element {} ({} ms)",
                k + 2,
                t[k + 1],
                k + 1,
                t[k]
            ),
        ));
    }
    for v in &mut t {
        *v /= 1000.0;
    }
    Ok(t)
}

/// Parses `aa3_dr.mat` (`time` ms, `speed` m/s, `steering` rad) held in memory.
pub fn parse_dr(bytes: &[u8], file: &Path) -> Result<Vec<Odometry>, DataError> {
    let reader = Reader::new(bytes, file)?;
    let time = times_ms(&reader, "time")?;
    let speed = vector(&reader, "speed", Some(time.len()))?;
    let steering = vector(&reader, "steering", Some(time.len()))?;
    Ok(time
        .iter()
        .zip(speed.iter().zip(&steering))
        .map(|(&time, (&speed, &steering))| Odometry {
            time,
            speed,
            steering,
        })
        .collect())
}

/// Reads `aa3_dr.mat`.
pub fn read_dr(path: &Path) -> Result<Vec<Odometry>, DataError> {
    parse_dr(&read_bytes(path)?, path)
}

/// Parses `aa3_gpsx.mat` (`timeGps` ms, `Lo_m` → x, `La_m` → y, metres) held in memory.
///
/// x = `Lo_m` (east), y = `La_m` (north), as ACFR's scripts plot them and as `gps.dat`
/// was made: `gps.dat` = R(−33°)·(`Lo_m` + 67, `La_m` + 39), times shifted by −20.967 s.
pub fn parse_gpsx(bytes: &[u8], file: &Path) -> Result<Vec<GpsFix>, DataError> {
    let reader = Reader::new(bytes, file)?;
    let time = times_ms(&reader, "timeGps")?;
    let x = vector(&reader, "Lo_m", Some(time.len()))?;
    let y = vector(&reader, "La_m", Some(time.len()))?;
    Ok(time
        .iter()
        .zip(x.iter().zip(&y))
        .map(|(&time, (&x, &y))| GpsFix { time, x, y })
        .collect())
}

/// Reads `aa3_gpsx.mat`.
pub fn read_gpsx(path: &Path) -> Result<Vec<GpsFix>, DataError> {
    parse_gpsx(&read_bytes(path)?, path)
}

/// Mask of the range bits of an `aa3_lsr2.mat` value (the upper 3 bits are flags).
pub const RANGE_MASK: u32 = 0x1FFF;

/// Calls `each(row, time, ranges)` for every scan of an `aa3_lsr2.mat`-style file held in
/// memory: `LASER` N×361 (cm; `v & 0x1FFF`; 8191 = no return, i.e. 81.91 m, beyond
/// [`crate::detect::MAX_RANGE`]) and `TLsr` N values (ms). A 361×N `LASER` is accepted too.
pub fn for_each_scan(
    bytes: &[u8],
    file: &Path,
    mut each: impl FnMut(usize, f64, &[f64]) -> Result<(), DataError>,
) -> Result<usize, DataError> {
    let reader = Reader::new(bytes, file)?;
    let time = times_ms(&reader, "TLsr")?;
    let laser = reader.numeric("LASER")?;
    let scans = time.len();
    let transposed = if laser.rows == scans && laser.cols == BEAMS {
        false
    } else if laser.rows == BEAMS && laser.cols == scans {
        true
    } else {
        return Err(variable_error(
            file,
            "LASER",
            format!(
                "is {}×{}, expected {scans}×{BEAMS} (one row per TLsr time)",
                laser.rows, laser.cols
            ),
        ));
    };
    let mut ranges = vec![0.0; BEAMS];
    for (scan, &t) in time.iter().enumerate() {
        for (beam, range) in ranges.iter_mut().enumerate() {
            let v = if transposed {
                laser.get(beam, scan)
            } else {
                laser.get(scan, beam)
            };
            if !(v.fract() == 0.0 && (0.0..=u32::MAX as f64).contains(&v)) {
                return Err(variable_error(
                    file,
                    "LASER",
                    format!(
                        "scan {} beam {beam}: {v} is not a non-negative integer (cm)",
                        scan + 1
                    ),
                ));
            }
            *range = ((v as u32) & RANGE_MASK) as f64 / 100.0;
        }
        each(scan + 1, t, &ranges)?;
    }
    Ok(scans)
}

/// Parses an `aa3_lsr2.mat`-style file held in memory, running the tree detector on every
/// scan; one frame per scan (possibly without detections), times in seconds.
pub fn parse_laser(bytes: &[u8], file: &Path) -> Result<Vec<LaserFrame>, DataError> {
    let mut frames = Vec::new();
    for_each_scan(bytes, file, |scan, time, ranges| {
        frames.push(detect_frame(file, scan, time, ranges)?);
        Ok(())
    })?;
    Ok(frames)
}

/// Reads `aa3_lsr2.mat`, keeping only the detections of each scan.
pub fn read_laser(path: &Path) -> Result<Vec<LaserFrame>, DataError> {
    parse_laser(&read_bytes(path)?, path)
}

/// Reads a 2×N (or N×2) variable as points.
pub(crate) fn points(bytes: &[u8], file: &Path, name: &str) -> Result<Vec<[f64; 2]>, DataError> {
    let a = parse_numeric(bytes, file, name)?;
    if a.rows == 2 {
        Ok((0..a.cols).map(|c| [a.get(0, c), a.get(1, c)]).collect())
    } else if a.cols == 2 {
        Ok((0..a.rows).map(|r| [a.get(r, 0), a.get(r, 1)]).collect())
    } else {
        Err(variable_error(
            file,
            name,
            format!("is {}×{}, expected 2×N (x; y)", a.rows, a.cols),
        ))
    }
}
