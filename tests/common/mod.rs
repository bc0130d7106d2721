//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The data folder holding `victoria-park/` and `simulator/`: `data/` beside the crate,
/// which `./data-fetch.sh --set all --maps` fills (CI: `--available --from
/// ../shared/data/victoria-park`), else `$VPSLAM_SHARED` (that folder, or one containing
/// `data/`). Panics with a message if neither exists, so that tests needing the real files
/// fail loudly instead of passing vacuously.
pub fn shared_data_dir() -> PathBuf {
    let mut candidates = vec![Path::new(env!("CARGO_MANIFEST_DIR")).join("data")];
    if let Some(dir) = std::env::var_os("VPSLAM_SHARED") {
        let dir = PathBuf::from(dir);
        candidates.push(dir.join("data"));
        candidates.push(dir);
    }
    for dir in &candidates {
        if dir.join("victoria-park/DRS.txt").is_file() {
            return dir.clone();
        }
    }
    panic!(
        "data folder not found (tried {candidates:?}): run `./data-fetch.sh --set all --maps` \
         (or with `--available --from ../shared/data/victoria-park`), or set VPSLAM_SHARED"
    );
}

/// `shared_data_dir()/victoria-park`.
pub fn victoria_park_dir() -> PathBuf {
    shared_data_dir().join("victoria-park")
}

/// A minimal MAT 5 writer for fixtures: numeric variables only, uncompressed.
pub struct MatWriter {
    big_endian: bool,
    out: Vec<u8>,
}

/// Storage of a fixture variable: (mi type code, bytes per element).
#[derive(Clone, Copy, Debug)]
pub enum Storage {
    Int8,
    UInt8,
    Int16,
    UInt16,
    Int32,
    UInt32,
    Single,
    Double,
    Int64,
    UInt64,
}

impl Storage {
    fn code(self) -> u32 {
        match self {
            Storage::Int8 => 1,
            Storage::UInt8 => 2,
            Storage::Int16 => 3,
            Storage::UInt16 => 4,
            Storage::Int32 => 5,
            Storage::UInt32 => 6,
            Storage::Single => 7,
            Storage::Double => 9,
            Storage::Int64 => 12,
            Storage::UInt64 => 13,
        }
    }
}

/// MATLAB class codes.
pub mod class {
    pub const CELL: u8 = 1;
    pub const CHAR: u8 = 4;
    pub const SPARSE: u8 = 5;
    pub const DOUBLE: u8 = 6;
    pub const SINGLE: u8 = 7;
    pub const INT8: u8 = 8;
    pub const UINT8: u8 = 9;
    pub const INT16: u8 = 10;
    pub const UINT16: u8 = 11;
    pub const INT32: u8 = 12;
    pub const UINT32: u8 = 13;
    pub const INT64: u8 = 14;
    pub const UINT64: u8 = 15;
}

impl MatWriter {
    pub fn new(big_endian: bool) -> Self {
        let mut out = Vec::new();
        let mut text = b"MATLAB 5.0 MAT-file, vpslam test fixture".to_vec();
        text.resize(116, b' ');
        out.extend_from_slice(&text);
        out.extend_from_slice(&[0; 8]);
        if big_endian {
            out.extend_from_slice(&[0x01, 0x00]);
            out.extend_from_slice(b"MI");
        } else {
            out.extend_from_slice(&[0x00, 0x01]);
            out.extend_from_slice(b"IM");
        }
        MatWriter { big_endian, out }
    }

    fn u32b(&self, v: u32) -> [u8; 4] {
        if self.big_endian {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        }
    }

    /// A data element (normal tag, or small format when `small` and ≤ 4 bytes).
    fn element(&self, ty: u32, data: &[u8], small: bool) -> Vec<u8> {
        let mut e = Vec::new();
        if small && data.len() <= 4 {
            e.extend_from_slice(&self.u32b(((data.len() as u32) << 16) | ty));
            e.extend_from_slice(data);
            e.resize(8, 0);
        } else {
            e.extend_from_slice(&self.u32b(ty));
            e.extend_from_slice(&self.u32b(data.len() as u32));
            e.extend_from_slice(data);
            while e.len() % 8 != 0 {
                e.push(0);
            }
        }
        e
    }

    /// Encodes `values` (column-major) in `storage`.
    pub fn encode(&self, storage: Storage, values: &[f64]) -> Vec<u8> {
        let be = self.big_endian;
        let mut b = Vec::new();
        macro_rules! put {
            ($t:ty) => {
                for &v in values {
                    let x = v as $t;
                    b.extend_from_slice(&if be { x.to_be_bytes() } else { x.to_le_bytes() });
                }
            };
        }
        match storage {
            Storage::Int8 => put!(i8),
            Storage::UInt8 => put!(u8),
            Storage::Int16 => put!(i16),
            Storage::UInt16 => put!(u16),
            Storage::Int32 => put!(i32),
            Storage::UInt32 => put!(u32),
            Storage::Single => put!(f32),
            Storage::Double => put!(f64),
            Storage::Int64 => put!(i64),
            Storage::UInt64 => put!(u64),
        }
        b
    }

    /// Adds a matrix variable with raw flags word, dims and pre-encoded real data.
    pub fn raw_variable(
        &mut self,
        name: &str,
        flags: u32,
        dims: &[i32],
        storage_code: u32,
        data: &[u8],
        small: bool,
    ) {
        let mut body = Vec::new();
        let mut f = self.u32b(flags).to_vec();
        f.extend_from_slice(&[0; 4]);
        body.extend(self.element(6, &f, false));
        let d: Vec<u8> = dims.iter().flat_map(|&x| self.u32b(x as u32)).collect();
        body.extend(self.element(5, &d, false));
        body.extend(self.element(1, name.as_bytes(), small));
        body.extend(self.element(storage_code, data, small));
        let m = self.element(14, &body, false);
        self.out.extend(m);
    }

    /// Adds a real numeric variable of class `class` stored as `storage`.
    pub fn variable(
        &mut self,
        name: &str,
        class: u8,
        rows: usize,
        cols: usize,
        storage: Storage,
        values: &[f64],
    ) {
        assert_eq!(values.len(), rows * cols);
        let data = self.encode(storage, values);
        self.raw_variable(
            name,
            class as u32,
            &[rows as i32, cols as i32],
            storage.code(),
            &data,
            true,
        );
    }

    /// Appends raw bytes (e.g. a foreign top-level element).
    pub fn raw(&mut self, bytes: &[u8]) {
        self.out.extend_from_slice(bytes);
    }

    pub fn finish(self) -> Vec<u8> {
        self.out
    }
}

/// Parses a laser-sample file: (time, 361 ranges) per line.
pub fn read_scans(path: &Path) -> Vec<(f64, Vec<f64>)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            (v[0], v[1..].to_vec())
        })
        .collect()
}

/// The `vpslam` binary of this build, with `RUST_BACKTRACE` unset (so that a panic would
/// show as one, not as a backtrace that a stderr check might mistake for a message).
pub fn vpslam() -> assert_cmd::Command {
    let mut c = assert_cmd::Command::cargo_bin("vpslam").expect("binary built");
    c.env_remove("RUST_BACKTRACE");
    c
}

/// The real detections set (`victoria_park_dir()`) cut to its first `seconds` of log time,
/// written into `dir`.
pub fn cut_into(seconds: f64, dir: &Path) {
    let src = victoria_park_dir();
    std::fs::create_dir_all(dir).expect("mkdir");
    for name in ["inputs.dat", "measurements.dat", "gps.dat"] {
        let text = std::fs::read_to_string(src.join(name)).expect("read dataset file");
        let kept: String = text
            .lines()
            .filter(|l| {
                l.split_whitespace()
                    .next()
                    .and_then(|t| t.parse::<f64>().ok())
                    .is_some_and(|t| t <= seconds)
            })
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(dir.join(name), kept).expect("write cut");
    }
}

/// [`cut_into`] a new temporary folder.
pub fn cut(seconds: f64) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    cut_into(seconds, dir.path());
    dir
}

/// A JSON file, parsed; panics naming the file.
pub fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The text contents of an SVG's `<text>` elements (entities decoded).
pub fn svg_texts(svg: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = svg;
    while let Some(i) = rest.find("<text") {
        let after = &rest[i..];
        let open = after.find('>').expect("text tag end") + 1;
        let close = after.find("</text>").expect("closing text");
        out.push(
            after[open..close]
                .trim()
                .replace("&lt;", "<")
                .replace("&gt;", ">")
                .replace("&quot;", "\"")
                .replace("&apos;", "'")
                .replace("&amp;", "&"),
        );
        rest = &after[close..];
    }
    out
}
