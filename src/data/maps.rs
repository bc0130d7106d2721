//! Landmark maps for the simulator: Bailey's `example_*.mat` files (`lm` 2×N landmarks,
//! `wp` 2×M way points, metres) and CSV files with an `x,y` header.

use std::path::Path;

use super::{matlab, DataError};

/// Points `[x, y]` in metres.
pub type Points = Vec<[f64; 2]>;

/// Reads a simulator map MAT-file: returns (landmarks `lm`, way points `wp`), each point
/// `[x, y]` in metres, in file order.
pub fn read_map_mat(path: &Path) -> Result<(Points, Points), DataError> {
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    parse_map_mat(&bytes, path)
}

/// [`read_map_mat`] on bytes in memory (`file` names them in messages).
pub fn parse_map_mat(bytes: &[u8], file: &Path) -> Result<(Points, Points), DataError> {
    let landmarks = matlab::points(bytes, file, "lm")?;
    let waypoints = matlab::points(bytes, file, "wp")?;
    for (name, points) in [("lm", &landmarks), ("wp", &waypoints)] {
        if let Some(k) = points
            .iter()
            .position(|p| !(p[0].is_finite() && p[1].is_finite()))
        {
            return Err(DataError::Variable {
                file: file.to_path_buf(),
                name: name.into(),
                message: format!("point {} is not finite", k + 1),
            });
        }
    }
    Ok((landmarks, waypoints))
}

/// Reads a CSV file of points with a header naming columns `x` and `y` (other columns
/// are ignored); every value must be a finite number.
pub fn read_map_csv(path: &Path) -> Result<Points, DataError> {
    let file = std::fs::File::open(path).map_err(|source| DataError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    parse_map_csv(std::io::BufReader::new(file), path)
}

/// [`read_map_csv`] on any reader (`file` names it in messages).
pub fn parse_map_csv<R: std::io::Read>(reader: R, file: &Path) -> Result<Points, DataError> {
    let csv_err = |line: usize, message: String| DataError::Csv {
        file: file.to_path_buf(),
        line,
        message,
    };
    let mut rdr = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(reader);
    let headers = rdr.headers().map_err(|e| csv_err(1, e.to_string()))?.clone();
    let column = |name: &str| headers.iter().position(|h| h == name);
    let (Some(cx), Some(cy)) = (column("x"), column("y")) else {
        let found = headers.iter().collect::<Vec<_>>().join(",");
        return Err(csv_err(
            1,
            format!("expected a header with columns `x` and `y`, found `{found}`"),
        ));
    };
    let mut out = Vec::new();
    for record in rdr.records() {
        let record = record.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line() as usize);
            csv_err(line, e.to_string())
        })?;
        let line = record.position().map_or(0, |p| p.line() as usize);
        let value = |k: usize, name: &str| -> Result<f64, DataError> {
            let text = record.get(k).unwrap_or("");
            match text.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(csv_err(
                    line,
                    format!(
                        "{name}: expected a finite number, found `{}`",
                        text.escape_debug()
                    ),
                )),
            }
        };
        out.push([value(cx, "x")?, value(cy, "y")?]);
    }
    Ok(out)
}
