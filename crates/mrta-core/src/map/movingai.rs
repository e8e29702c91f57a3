//! MovingAI `.map` files: `type octile`, `height H`, `width W`, `map`, then H rows of W cells.
//! Passable: `.` `G` `S`; blocked: `@` `O` `T` `W`.

use std::path::{Path, PathBuf};

use super::grid::{Cell, Grid};

/// Largest map accepted by default, in cells per side.
pub const DEFAULT_MAX_SIDE: u32 = 4096;

/// A malformed map file, located by file, line and column (both 1-based).
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    #[error("{file}: cannot read: {source}")]
    Io { file: PathBuf, source: std::io::Error },
    #[error("{file}:{line}:{column}: {message}")]
    Syntax { file: PathBuf, line: usize, column: usize, message: String },
}

/// Limits checked while parsing, before any allocation that depends on the header.
#[derive(Debug, Clone, Copy)]
pub struct MapLimits {
    pub max_width: u32,
    pub max_height: u32,
}

impl Default for MapLimits {
    fn default() -> Self {
        Self { max_width: DEFAULT_MAX_SIDE, max_height: DEFAULT_MAX_SIDE }
    }
}

/// Reads and parses a map file with the default limits.
pub fn read_map(path: &Path) -> Result<Grid, MapError> {
    read_map_with(path, MapLimits::default())
}

pub fn read_map_with(path: &Path, limits: MapLimits) -> Result<Grid, MapError> {
    let text =
        std::fs::read_to_string(path).map_err(|source| MapError::Io { file: path.to_path_buf(), source })?;
    parse_map(&text, path, limits)
}

/// Parses the text of a map file; `file` only names it in errors.
///
/// ```
/// use mrta_core::map::{parse_map, MapLimits};
/// let g = parse_map("type octile\nheight 2\nwidth 3\nmap\n.@.\n...\n", "m.map".as_ref(), MapLimits::default()).unwrap();
/// assert_eq!((g.width(), g.height(), g.free_count()), (3, 2, 5));
/// let err = parse_map("type octile\nheight 2\nwidth 3\nmap\n.@.\n.x.\n", "m.map".as_ref(), MapLimits::default()).unwrap_err();
/// assert_eq!(err.to_string(), "m.map:6:2: unknown cell character 'x' (passable: . G S; blocked: @ O T W)");
/// ```
pub fn parse_map(text: &str, file: &Path, limits: MapLimits) -> Result<Grid, MapError> {
    let err = |line: usize, column: usize, message: String| MapError::Syntax {
        file: file.to_path_buf(),
        line,
        column,
        message,
    };
    // Lines with their 1-based numbers, CRLF tolerated.
    let mut lines =
        text.split('\n').map(|l| l.strip_suffix('\r').unwrap_or(l)).enumerate().map(|(i, l)| (i + 1, l));
    let end_line = text.split('\n').count() + 1;
    let mut header = |key: &str| -> Result<(usize, Option<String>), MapError> {
        let (n, line) =
            lines.next().ok_or_else(|| err(end_line, 1, format!("missing header line `{key}`")))?;
        let mut parts = line.split_whitespace();
        match parts.next() {
            Some(k) if k == key => {}
            Some(k) => return Err(err(n, 1, format!("expected `{key}`, found `{k}`"))),
            None => return Err(err(n, 1, format!("expected `{key}`, found an empty line"))),
        }
        let value = parts.next().map(str::to_string);
        if let Some(extra) = parts.next() {
            let col = line.find(extra).unwrap_or(0) + 1;
            return Err(err(n, col, format!("unexpected `{extra}` after `{key}`")));
        }
        Ok((n, value))
    };
    let (n, kind) = header("type")?;
    if kind.as_deref() != Some("octile") {
        return Err(err(n, 6, format!("map type must be `octile`, found {:?}", kind.unwrap_or_default())));
    }
    let mut side = |key: &str, max: u32| -> Result<u32, MapError> {
        let (n, v) = header(key)?;
        let col = key.len() + 2;
        let v = v.ok_or_else(|| err(n, col, format!("`{key}` needs a number")))?;
        let value: u32 =
            v.parse().map_err(|_| err(n, col, format!("`{key}` must be a positive integer, found `{v}`")))?;
        if value == 0 {
            return Err(err(n, col, format!("`{key}` must be at least 1")));
        }
        if value > max {
            return Err(err(n, col, format!("{key} {value} is over the limit of {max}")));
        }
        Ok(value)
    };
    let height = side("height", limits.max_height)?;
    let width = side("width", limits.max_width)?;
    let (n, extra) = header("map")?;
    if extra.is_some() {
        return Err(err(n, 5, "unexpected text after `map`".into()));
    }
    let mut grid = Grid::blocked(width, height);
    let mut last_line = n;
    for y in 0..height {
        let (n, row) = lines
            .next()
            .ok_or_else(|| err(last_line + 1, 1, format!("expected {height} map rows, found {y}")))?;
        last_line = n;
        if row.is_empty() {
            return Err(err(n, 1, format!("expected {height} map rows, found {y}")));
        }
        let mut count = 0u32;
        for (col, ch) in row.chars().enumerate() {
            let free = match ch {
                '.' | 'G' | 'S' => true,
                '@' | 'O' | 'T' | 'W' => false,
                other => {
                    return Err(err(
                        n,
                        col + 1,
                        format!("unknown cell character {other:?} (passable: . G S; blocked: @ O T W)"),
                    ));
                }
            };
            if count == width {
                return Err(err(n, col + 1, format!("row is longer than the width {width}")));
            }
            grid.set(Cell::new(count, y), free);
            count += 1;
        }
        if count < width {
            return Err(err(n, count as usize + 1, format!("row has {count} cells, expected {width}")));
        }
    }
    if let Some((n, line)) = lines.find(|(_, l)| !l.trim().is_empty()) {
        let col = line.len() - line.trim_start().len() + 1;
        return Err(err(n, col, format!("unexpected text after the {height} map rows")));
    }
    Ok(grid)
}

/// The MovingAI text of a grid (`.` free, `@` blocked, LF line ends).
pub fn to_movingai(grid: &Grid) -> String {
    let mut s = format!("type octile\nheight {}\nwidth {}\nmap\n", grid.height(), grid.width());
    s.reserve(grid.len() + grid.height() as usize);
    for y in 0..grid.height() {
        for x in 0..grid.width() {
            s.push(if grid.is_free(Cell::new(x, y)) { '.' } else { '@' });
        }
        s.push('\n');
    }
    s
}

pub fn write_map(path: &Path, grid: &Grid) -> Result<(), MapError> {
    std::fs::write(path, to_movingai(grid))
        .map_err(|source| MapError::Io { file: path.to_path_buf(), source })
}
