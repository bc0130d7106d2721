//! Shared pieces of the text parsers: a bounded line reader and a cursor that reads
//! whitespace-separated numbers of one line with nom, reporting `file:line:column`.
//!
//! Columns are 1-based byte offsets into the line (the files are ASCII). Fields may be
//! separated by any run of spaces and tabs; a trailing `\r` (the ACFR files use CRLF) is
//! ignored. Numbers are decimal (`12`, `-0.5`, `1e-3`); `nan`, `inf` and anything that does
//! not fit in a finite `f64` are errors.

use std::borrow::Cow;
use std::io::{BufRead, Read};
use std::path::Path;

use nom::number::complete::recognize_float;

use super::DataError;

/// Longest line accepted (bytes, without the line break). A LASER.txt row is about 2.3 kB;
/// the limit only exists so that a file without line breaks is rejected after reading
/// 64 KiB instead of being loaded whole.
pub const MAX_LINE_BYTES: usize = 1 << 16;

/// Longest piece of offending input quoted in an error message.
const MAX_QUOTE: usize = 32;

/// Reads one line at a time into a reused buffer, never more than [`MAX_LINE_BYTES`].
pub(crate) struct LineReader<'p, R> {
    reader: R,
    buf: Vec<u8>,
    line_no: usize,
    file: &'p Path,
}

impl<'p, R: BufRead> LineReader<'p, R> {
    pub(crate) fn new(reader: R, file: &'p Path) -> Self {
        LineReader {
            reader,
            buf: Vec::with_capacity(4096),
            line_no: 0,
            file,
        }
    }

    /// The next line without its `\n` / `\r\n`, and its 1-based number; `None` at the end.
    pub(crate) fn next_line(&mut self) -> Result<Option<(usize, &[u8])>, DataError> {
        self.buf.clear();
        let limit = MAX_LINE_BYTES as u64 + 2; // room for "\r\n"
        let n = Read::take(&mut self.reader, limit)
            .read_until(b'\n', &mut self.buf)
            .map_err(|source| DataError::Io {
                file: self.file.to_path_buf(),
                source,
            })?;
        if n == 0 {
            return Ok(None);
        }
        self.line_no += 1;
        let mut line: &[u8] = &self.buf;
        if let Some(rest) = line.strip_suffix(b"\n") {
            line = rest;
        }
        if let Some(rest) = line.strip_suffix(b"\r") {
            line = rest;
        }
        if line.len() > MAX_LINE_BYTES {
            return Err(DataError::LineTooLong {
                file: self.file.to_path_buf(),
                line: self.line_no,
                limit: MAX_LINE_BYTES,
            });
        }
        Ok(Some((self.line_no, line)))
    }
}

/// Opens `path` for buffered line reading.
pub(crate) fn open(path: &Path) -> Result<std::io::BufReader<std::fs::File>, DataError> {
    let file = std::fs::File::open(path).map_err(|source| DataError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    Ok(std::io::BufReader::with_capacity(1 << 16, file))
}

/// Names of the columns of a row format, for messages.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Columns {
    /// A fixed list of named columns.
    Fixed(&'static [&'static str]),
    /// `time` followed by `n` laser ranges.
    Laser(usize),
}

impl Columns {
    pub(crate) fn count(self) -> usize {
        match self {
            Columns::Fixed(names) => names.len(),
            Columns::Laser(n) => n + 1,
        }
    }

    pub(crate) fn name(self, k: usize) -> Cow<'static, str> {
        match self {
            Columns::Fixed(names) => Cow::Borrowed(names.get(k).copied().unwrap_or("extra column")),
            Columns::Laser(_) if k == 0 => Cow::Borrowed("time"),
            Columns::Laser(_) => Cow::Owned(format!("range {}", k - 1)),
        }
    }

    pub(crate) fn describe(self) -> String {
        match self {
            Columns::Fixed(names) => names.join(", "),
            Columns::Laser(n) => format!("time and {n} ranges"),
        }
    }
}

fn is_space(b: u8) -> bool {
    b == b' ' || b == b'\t' || b == b'\r'
}

/// Quotes the token starting at the beginning of `rest` for an error message.
pub(crate) fn quote(rest: &[u8]) -> String {
    let end = rest.iter().position(|&b| is_space(b)).unwrap_or(rest.len());
    let cut = end.min(MAX_QUOTE);
    let text = String::from_utf8_lossy(&rest[..cut]);
    let mut out: String = text.escape_debug().collect();
    if end > cut {
        out.push('…');
    }
    out
}

/// Exact powers of ten (all representable in f64).
const POW10: [f64; 16] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15,
];

/// Fast path for plain decimals (`-12.345`: sign, ≤ 15 digits, optional point, no
/// exponent) followed by a space or the end: `m / 10^k` with `m < 2^53` and `10^k`
/// exact is one correctly rounded division, so the result equals `str::parse` bit for
/// bit (Clinger 1990). Returns the value and the token length, or `None` to fall back
/// to the general parser.
fn plain_decimal(rest: &[u8]) -> Option<(f64, usize)> {
    let mut i = 0;
    let negative = match rest.first() {
        Some(b'-') => {
            i = 1;
            true
        }
        Some(b'+') => {
            i = 1;
            false
        }
        _ => false,
    };
    let mut mantissa: u64 = 0;
    let mut digits = 0;
    let mut decimals = 0;
    let mut seen_point = false;
    while let Some(&b) = rest.get(i) {
        match b {
            b'0'..=b'9' => {
                mantissa = mantissa * 10 + u64::from(b - b'0');
                digits += 1;
                if seen_point {
                    decimals += 1;
                }
                if digits > 15 {
                    return None;
                }
            }
            b'.' if !seen_point => seen_point = true,
            _ => break,
        }
        i += 1;
    }
    if digits == 0 || rest.get(i).is_some_and(|&b| !is_space(b)) {
        return None;
    }
    let value = mantissa as f64 / POW10[decimals];
    Some((if negative { -value } else { value }, i))
}

/// Reads the fields of one line in order.
pub(crate) struct Row<'a> {
    line: &'a [u8],
    pos: usize,
    line_no: usize,
    file: &'a Path,
    columns: Columns,
}

impl<'a> Row<'a> {
    pub(crate) fn new(line: &'a [u8], line_no: usize, file: &'a Path, columns: Columns) -> Self {
        Row {
            line,
            pos: 0,
            line_no,
            file,
            columns,
        }
    }

    fn skip_space(&mut self) {
        while self.pos < self.line.len() && is_space(self.line[self.pos]) {
            self.pos += 1;
        }
    }

    /// 1-based column of the next unread byte.
    pub(crate) fn column(&self) -> usize {
        self.pos + 1
    }

    pub(crate) fn line_no(&self) -> usize {
        self.line_no
    }

    fn missing(&self, k: usize) -> DataError {
        DataError::ColumnCount {
            file: self.file.to_path_buf(),
            line: self.line_no,
            column: self.column(),
            expected: self.columns.count(),
            found: k,
            names: self.columns.describe(),
        }
    }

    pub(crate) fn bad(&self, k: usize, column: usize, expected: &str, found: String) -> DataError {
        DataError::Parse {
            file: self.file.to_path_buf(),
            line: self.line_no,
            column,
            field: self.columns.name(k).into_owned(),
            expected: expected.to_string(),
            found,
        }
    }

    /// Field `k` as a finite number; returns the value and its 1-based column.
    pub(crate) fn float(&mut self, k: usize) -> Result<(f64, usize), DataError> {
        self.skip_space();
        if self.pos >= self.line.len() {
            return Err(self.missing(k));
        }
        let column = self.column();
        let rest = &self.line[self.pos..];
        if let Some((v, len)) = plain_decimal(rest) {
            self.pos += len;
            return Ok((v, column));
        }
        let parsed = recognize_float::<_, nom::error::Error<&[u8]>>(rest);
        let Ok((after, digits)) = parsed else {
            return Err(self.bad(k, column, "a number", quote(rest)));
        };
        if after.first().is_some_and(|&b| !is_space(b)) {
            return Err(self.bad(k, column, "a number", quote(rest)));
        }
        // recognize_float only accepts ASCII sign, digits, '.', 'e'/'E'.
        let value = std::str::from_utf8(digits)
            .ok()
            .and_then(|s| s.parse::<f64>().ok());
        match value {
            Some(v) if v.is_finite() => {
                self.pos += digits.len();
                Ok((v, column))
            }
            _ => Err(self.bad(k, column, "a finite number", quote(rest))),
        }
    }

    /// Field `k` as a non-negative integer.
    pub(crate) fn uint(&mut self, k: usize) -> Result<(u64, usize), DataError> {
        self.skip_space();
        if self.pos >= self.line.len() {
            return Err(self.missing(k));
        }
        let column = self.column();
        let rest = &self.line[self.pos..];
        let parsed = nom::character::complete::u64::<_, nom::error::Error<&[u8]>>(rest);
        match parsed {
            Ok((after, v)) if after.first().is_none_or(|&b| is_space(b)) => {
                self.pos = self.line.len() - after.len();
                Ok((v, column))
            }
            _ => Err(self.bad(k, column, "a non-negative integer", quote(rest))),
        }
    }

    /// Checks that nothing but spaces follows the last field.
    pub(crate) fn end(&mut self) -> Result<(), DataError> {
        self.skip_space();
        if self.pos >= self.line.len() {
            return Ok(());
        }
        let column = self.column();
        let mut extra = 0;
        let mut in_token = false;
        for &b in &self.line[self.pos..] {
            if is_space(b) {
                in_token = false;
            } else if !in_token {
                in_token = true;
                extra += 1;
            }
        }
        Err(DataError::ColumnCount {
            file: self.file.to_path_buf(),
            line: self.line_no,
            column,
            expected: self.columns.count(),
            found: self.columns.count() + extra,
            names: self.columns.describe(),
        })
    }
}

/// Enforces that times never decrease (equal times are allowed and keep file order).
pub(crate) struct TimeOrder {
    previous: Option<(f64, usize)>,
}

impl TimeOrder {
    pub(crate) fn new() -> Self {
        TimeOrder { previous: None }
    }

    pub(crate) fn check(&mut self, time: f64, row: &Row<'_>, column: usize) -> Result<(), DataError> {
        if let Some((previous, previous_line)) = self.previous {
            if time < previous {
                return Err(DataError::TimeBackwards {
                    file: row.file.to_path_buf(),
                    line: row.line_no,
                    column,
                    time,
                    previous,
                    previous_line,
                });
            }
        }
        self.previous = Some((time, row.line_no));
        Ok(())
    }
}

/// Parses every line of `reader` as a row of `N` numbers and hands it to `emit`.
/// Errors on an empty input, a wrong column count, a non-number or decreasing times
/// (column 0 is the time).
pub(crate) fn read_rows<const N: usize, R: BufRead>(
    reader: R,
    file: &Path,
    names: &'static [&'static str; N],
    emit: impl FnMut([f64; N]),
) -> Result<(), DataError> {
    read_rows_checked(reader, file, names, |_| Ok(()), emit)
}

/// [`read_rows`] that also checks each row's values: `check` returns `Err((k, expected))`
/// when field `k` is outside its range, reported at that field's line and column.
pub(crate) fn read_rows_checked<const N: usize, R: BufRead>(
    reader: R,
    file: &Path,
    names: &'static [&'static str; N],
    mut check: impl FnMut(&[f64; N]) -> Result<(), (usize, &'static str)>,
    mut emit: impl FnMut([f64; N]),
) -> Result<(), DataError> {
    let mut lines = LineReader::new(reader, file);
    let mut order = TimeOrder::new();
    let columns = Columns::Fixed(names);
    let mut any = false;
    while let Some((line_no, line)) = lines.next_line()? {
        any = true;
        let mut row = Row::new(line, line_no, file, columns);
        let mut values = [0.0; N];
        let mut value_columns = [1; N];
        for (k, value) in values.iter_mut().enumerate() {
            let (v, column) = row.float(k)?;
            value_columns[k] = column;
            *value = v;
        }
        row.end()?;
        if let Err((k, expected)) = check(&values) {
            let column = value_columns[k];
            return Err(row.bad(k, column, expected, quote(&line[column - 1..])));
        }
        order.check(values[0], &row, value_columns[0])?;
        emit(values);
    }
    if !any {
        return Err(DataError::Empty {
            file: file.to_path_buf(),
            expected: columns.describe(),
        });
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const NAMES: &[&str; 3] = &["time", "speed", "steering"];

    fn parse(text: &str) -> Result<Vec<[f64; 3]>, DataError> {
        let mut out = Vec::new();
        read_rows(text.as_bytes(), Path::new("DRS.txt"), NAMES, |r| out.push(r))?;
        Ok(out)
    }

    #[test]
    fn crlf_tabs_and_padding() {
        let rows = parse("0.973\t 0.000\t-0.0011\r\n   1.5    2  -3e-1\n").unwrap();
        assert_eq!(rows, vec![[0.973, 0.0, -0.0011], [1.5, 2.0, -0.3]]);
    }

    #[test]
    fn nan_is_reported_with_location() {
        let err = parse("1\t2\t3\n2\t0.5\tnan\n").unwrap_err();
        assert_eq!(
            err.to_string(),
            "DRS.txt:2:7: steering: expected a number, found `nan`"
        );
    }

    #[test]
    fn overflow_is_not_finite() {
        let err = parse("1 2 1e999\n").unwrap_err();
        assert_eq!(
            err.to_string(),
            "DRS.txt:1:5: steering: expected a finite number, found `1e999`"
        );
    }

    #[test]
    fn number_glued_to_text() {
        let err = parse("1 2.5x 3\n").unwrap_err();
        assert_eq!(
            err.to_string(),
            "DRS.txt:1:3: speed: expected a number, found `2.5x`"
        );
    }

    proptest::proptest! {
        #[test]
        fn fast_path_equals_std_parse(m in 0u64..1_000_000_000_000_000, decimals in 0usize..16, neg in proptest::bool::ANY) {
            let digits = format!("{m:0>width$}", width = decimals + 1);
            let (int, frac) = digits.split_at(digits.len() - decimals);
            let text = format!("{}{int}{}{frac}", if neg { "-" } else { "" }, if decimals > 0 { "." } else { "" });
            let want: f64 = text.parse().unwrap();
            let line = format!("{text} 1 2");
            let mut row = Row::new(line.as_bytes(), 1, Path::new("f"), Columns::Fixed(NAMES));
            let (got, _) = row.float(0).unwrap();
            proptest::prop_assert_eq!(got.to_bits(), want.to_bits(), "{}", text);
        }
    }

    #[test]
    fn fast_path_declines_what_it_cannot_do_exactly() {
        assert_eq!(plain_decimal(b"1.5 x"), Some((1.5, 3)));
        assert_eq!(plain_decimal(b"1e5"), None);
        assert_eq!(plain_decimal(b"1234567890123456"), None);
        assert_eq!(plain_decimal(b"."), None);
        assert_eq!(plain_decimal(b"1.2.3"), None);
        assert_eq!(plain_decimal(b"-"), None);
        // The general path still takes them.
        let rows = parse("1e1 1234567890123456.5 .5\n").unwrap();
        assert_eq!(rows, vec![[10.0, 1234567890123456.5, 0.5]]);
    }

    #[test]
    fn integers() {
        let line = b" 12\t7 x";
        let mut row = Row::new(line, 1, Path::new("f"), Columns::Fixed(&["a", "b", "c"]));
        assert_eq!(row.uint(0).unwrap(), (12, 2));
        assert_eq!(row.uint(1).unwrap(), (7, 5));
        assert!(row.uint(2).is_err());
    }
}
