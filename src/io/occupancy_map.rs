//! Occupancy-grid maps in ROS `map_server`'s format: a YAML file of metadata beside a
//! greyscale image (PGM, binary `P5` or text `P2`), the format `map_saver`, AMCL, Cartographer
//! and slam_toolbox exchange maps in.
//!
//! ```text
//! image: rooms.pgm          the image, relative to the YAML file
//! resolution: 0.1           metres per pixel
//! origin: [0.0, 0.0, 0.0]   the pose of the lower-left pixel (x, y, yaw); yaw must be 0
//! negate: 0                 1: white is occupied
//! occupied_thresh: 0.65     p > occupied_thresh is occupied, with p = (255 − v)/255
//! free_thresh: 0.196        p < free_thresh is free
//! mode: trinary             (optional; the only mode read)
//! ```
//!
//! The image's first row is the top of the map (largest y). Cells that are neither free nor
//! occupied (unknown, grey) count as occupied: the robot cannot be there and rays stop there.
//! [`write_occupancy_map`] writes the image as `map_saver` does (0 occupied, 254 free) and
//! reading it back gives the same grid, and writing that the same bytes.

use std::path::{Path, PathBuf};

use nalgebra::Vector2;

use super::atomic::write_atomically;
use super::error::LoadError;
use crate::models::OccupancyGrid;

/// The image value [`write_occupancy_map`] gives an occupied cell.
const OCCUPIED_VALUE: u8 = 0;
/// The image value [`write_occupancy_map`] gives a free cell.
const FREE_VALUE: u8 = 254;

/// The metadata of a map's YAML file.
struct MapHeader {
    image: PathBuf,
    resolution: f64,
    origin: Vector2<f64>,
    negate: bool,
    /// Below it a cell is free; above it occupied or unknown, which both block the robot (so
    /// `occupied_thresh` is checked but not needed).
    free_thresh: f64,
}

fn parse_error(path: &Path, line: usize, message: String) -> LoadError {
    LoadError::Parse {
        path: path.to_owned(),
        line,
        column: 1,
        message,
    }
}

/// Reads the YAML metadata (`key: value` lines; `#` starts a comment).
fn parse_header(text: &str, path: &Path) -> Result<MapHeader, LoadError> {
    let mut image = None;
    let mut resolution = None;
    let mut origin = None;
    let (mut negate, mut occupied_thresh, mut free_thresh) = (false, 0.65, 0.196);
    for (idx, raw) in text.lines().enumerate() {
        let line = idx + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let err = |message: String| parse_error(path, line, message);
        let Some((key, value)) = content.split_once(':') else {
            return Err(err(format!("expected `key: value`, found `{content}`")));
        };
        let value = value.trim().trim_matches(|c| c == '"' || c == '\'');
        let number = |what: &str| -> Result<f64, LoadError> {
            value
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| err(format!("expected a number for {what}, found `{value}`")))
        };
        match key.trim() {
            "image" if !value.is_empty() => image = Some(PathBuf::from(value)),
            "image" => return Err(err("expected the image's file name after `image:`".into())),
            "resolution" => {
                let r = number("the resolution (m per pixel)")?;
                if r <= 0.0 {
                    return Err(err(format!(
                        "the resolution must be a positive length in metres, found {r}"
                    )));
                }
                resolution = Some(r);
            }
            "origin" => {
                let inner = value
                    .strip_prefix('[')
                    .and_then(|v| v.strip_suffix(']'))
                    .ok_or_else(|| err(format!("expected `[x, y, yaw]`, found `{value}`")))?;
                let parts: Vec<f64> = inner
                    .split(',')
                    .map(|p| p.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
                    .collect::<Option<_>>()
                    .filter(|p: &Vec<f64>| p.len() == 3)
                    .ok_or_else(|| {
                        err(format!(
                            "expected three numbers `[x, y, yaw]`, found `{value}`"
                        ))
                    })?;
                if parts[2] != 0.0 {
                    return Err(err(format!(
                        "a rotated map (origin yaw {}) is not supported: expected yaw 0",
                        parts[2]
                    )));
                }
                origin = Some(Vector2::new(parts[0], parts[1]));
            }
            "negate" => {
                negate = match value {
                    "0" | "false" => false,
                    "1" | "true" => true,
                    _ => return Err(err(format!("expected `negate: 0` or `1`, found `{value}`"))),
                }
            }
            "occupied_thresh" => occupied_thresh = number("occupied_thresh")?,
            "free_thresh" => free_thresh = number("free_thresh")?,
            "mode" if value == "trinary" => {}
            "mode" => {
                return Err(err(format!(
                    "expected `mode: trinary` (the only mode read), found `{value}`"
                )));
            }
            other => {
                return Err(err(format!(
                    "expected one of image, resolution, origin, negate, occupied_thresh, free_thresh, mode; found `{other}`"
                )));
            }
        }
    }
    let missing = |key: &str| LoadError::Invalid {
        path: path.to_owned(),
        message: format!("expected a `{key}:` line in the map's YAML, found none"),
    };
    if !(0.0..=1.0).contains(&free_thresh)
        || !(0.0..=1.0).contains(&occupied_thresh)
        || free_thresh > occupied_thresh
    {
        return Err(LoadError::Invalid {
            path: path.to_owned(),
            message: format!(
                "expected 0 ≤ free_thresh ≤ occupied_thresh ≤ 1, found {free_thresh} and {occupied_thresh}"
            ),
        });
    }
    Ok(MapHeader {
        image: image.ok_or_else(|| missing("image"))?,
        resolution: resolution.ok_or_else(|| missing("resolution"))?,
        origin: origin.ok_or_else(|| missing("origin"))?,
        negate,
        free_thresh,
    })
}

/// A greyscale image: `width × height` values in `0..=maxval`, first row at the top.
struct Greyscale {
    width: usize,
    height: usize,
    maxval: u32,
    pixels: Vec<u32>,
}

/// The whitespace-separated tokens of a PGM header (or a `P2` body), `#` comments skipped.
struct Tokens<'a> {
    bytes: &'a [u8],
    pos: usize,
    line: usize,
}

impl Tokens<'_> {
    /// The next token and its line.
    fn next(&mut self) -> Option<(String, usize)> {
        loop {
            match self.bytes.get(self.pos) {
                Some(b'#') => {
                    while self.bytes.get(self.pos).is_some_and(|&b| b != b'\n') {
                        self.pos += 1;
                    }
                }
                Some(b) if b.is_ascii_whitespace() => {
                    self.line += usize::from(*b == b'\n');
                    self.pos += 1;
                }
                Some(_) => break,
                None => return None,
            }
        }
        let start = self.pos;
        while self
            .bytes
            .get(self.pos)
            .is_some_and(|b| !b.is_ascii_whitespace())
        {
            self.pos += 1;
        }
        Some((
            String::from_utf8_lossy(&self.bytes[start..self.pos]).into_owned(),
            self.line,
        ))
    }
}

/// Reads a PGM image, binary (`P5`) or text (`P2`).
fn parse_pgm(bytes: &[u8], path: &Path) -> Result<Greyscale, LoadError> {
    let mut tokens = Tokens {
        bytes,
        pos: 0,
        line: 1,
    };
    let (magic, _) = tokens.next().unwrap_or_default();
    if magic != "P5" && magic != "P2" {
        return Err(parse_error(
            path,
            1,
            format!("expected a PGM image (`P5` or `P2`), found `{magic}`"),
        ));
    }
    let mut header = [0u32; 3];
    for (value, what) in header.iter_mut().zip(["width", "height", "maxval"]) {
        let (text, at) = tokens.next().ok_or_else(|| {
            parse_error(
                path,
                tokens.line,
                format!("expected the image's {what}, found the end"),
            )
        })?;
        *value = text
            .parse::<u32>()
            .ok()
            .filter(|v| *v > 0 && (what != "maxval" || *v < 65536))
            .ok_or_else(|| {
                parse_error(
                    path,
                    at,
                    format!("expected a positive integer for the {what}, found `{text}`"),
                )
            })?;
    }
    let [width, height, maxval] = header;
    let count = width as usize * height as usize;
    let pixels: Vec<u32> = if magic == "P5" {
        // One whitespace byte separates the header from the data.
        let data = &bytes[(tokens.pos + 1).min(bytes.len())..];
        let wide = maxval > 255;
        let need = count * if wide { 2 } else { 1 };
        if data.len() != need {
            return Err(LoadError::Invalid {
                path: path.to_owned(),
                message: format!(
                    "expected {width} × {height} pixels ({need} bytes) after the header, found {} bytes",
                    data.len()
                ),
            });
        }
        if wide {
            data.chunks(2)
                .map(|b| u32::from(b[0]) << 8 | u32::from(b[1]))
                .collect()
        } else {
            data.iter().map(|&b| u32::from(b)).collect()
        }
    } else {
        let mut values = Vec::with_capacity(count);
        while let Some((text, at)) = tokens.next() {
            let v = text.parse::<u32>().ok().filter(|v| *v <= maxval);
            values.push(v.ok_or_else(|| {
                parse_error(
                    path,
                    at,
                    format!("expected a pixel value in 0..={maxval}, found `{text}`"),
                )
            })?);
        }
        if values.len() != count {
            return Err(LoadError::Invalid {
                path: path.to_owned(),
                message: format!(
                    "expected {width} × {height} = {count} pixel values, found {}",
                    values.len()
                ),
            });
        }
        values
    };
    if let Some(v) = pixels.iter().find(|&&v| v > maxval) {
        return Err(LoadError::Invalid {
            path: path.to_owned(),
            message: format!("a pixel value {v} above the image's maxval {maxval}"),
        });
    }
    Ok(Greyscale {
        width: width as usize,
        height: height as usize,
        maxval,
        pixels,
    })
}

/// Reads an occupancy-grid map: the YAML file at `path` and the image it names (module docs).
pub fn load_occupancy_map(path: &Path) -> Result<OccupancyGrid, LoadError> {
    let read = |p: &Path| {
        std::fs::read(p).map_err(|source| LoadError::Io {
            path: p.to_owned(),
            source,
        })
    };
    let yaml = read(path)?;
    let text = String::from_utf8(yaml).map_err(|_| LoadError::Invalid {
        path: path.to_owned(),
        message: "expected a YAML text file, found bytes that are not UTF-8".into(),
    })?;
    let header = parse_header(&text, path)?;
    let image_path = path.parent().unwrap_or(Path::new("")).join(&header.image);
    let image = parse_pgm(&read(&image_path)?, &image_path)?;
    let mut grid = OccupancyGrid::new(image.width, image.height, header.resolution, header.origin)
        .map_err(|e| LoadError::Invalid {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
    let maxval = f64::from(image.maxval);
    for row in 0..image.height {
        for i in 0..image.width {
            let v = f64::from(image.pixels[row * image.width + i]) / maxval;
            let p = if header.negate { v } else { 1.0 - v };
            let free = p < header.free_thresh;
            // Occupied (p > occupied_thresh) and unknown cells both block the robot.
            grid.set(i, image.height - 1 - row, !free);
        }
    }
    Ok(grid)
}

/// The YAML text of a map whose image is `image` (file name, beside the YAML).
fn header_text(grid: &OccupancyGrid, image: &str) -> String {
    let o = grid.origin();
    format!(
        "image: {image}\nresolution: {}\norigin: [{}, {}, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        grid.resolution(),
        o.x,
        o.y
    )
}

/// The binary PGM of `grid`: 0 occupied, 254 free, the top row (largest y) first.
fn pgm_bytes(grid: &OccupancyGrid) -> Vec<u8> {
    let (width, height) = grid.size();
    let mut bytes = format!("P5\n# tether occupancy grid\n{width} {height}\n255\n").into_bytes();
    for j in (0..height).rev() {
        bytes.extend((0..width).map(|i| {
            if grid.is_occupied_cell(i, j) {
                OCCUPIED_VALUE
            } else {
                FREE_VALUE
            }
        }));
    }
    bytes
}

/// Writes `grid` as `path` (YAML) and the image beside it, named as `path` with the extension
/// `.pgm`; each file atomically, the image first.
pub fn write_occupancy_map(path: &Path, grid: &OccupancyGrid) -> std::io::Result<()> {
    let image = path.with_extension("pgm");
    let name = image
        .file_name()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "no file name"))?
        .to_string_lossy()
        .into_owned();
    let bytes = pgm_bytes(grid);
    write_atomically(&image, |w| w.write_all(&bytes))?;
    let text = header_text(grid, &name);
    write_atomically(path, |w| w.write_all(text.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("tether-map-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_written_map_reads_back_as_the_same_grid_and_bytes() {
        let mut grid = OccupancyGrid::new(7, 4, 0.25, Vector2::new(-1.5, 2.0)).unwrap();
        for (i, j) in [(0, 0), (6, 3), (2, 1), (3, 3)] {
            grid.set(i, j, true);
        }
        let dir = scratch("round-trip");
        let path = dir.join("m.yaml");
        write_occupancy_map(&path, &grid).unwrap();
        let back = load_occupancy_map(&path).unwrap();
        assert_eq!(back, grid);
        let (yaml, pgm) = (
            std::fs::read(&path).unwrap(),
            std::fs::read(dir.join("m.pgm")).unwrap(),
        );
        let again = dir.join("again.yaml");
        write_occupancy_map(&again, &back).unwrap();
        assert_eq!(std::fs::read(dir.join("again.pgm")).unwrap(), pgm);
        let yaml_again = std::fs::read_to_string(&again).unwrap();
        assert_eq!(yaml_again.replace("again.pgm", "m.pgm").into_bytes(), yaml);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_text_pgm_with_grey_cells_and_negate() {
        let dir = scratch("p2");
        // Row 0 is the top: the occupied pixel (0) is cell (0, 1); 205 (grey) is unknown.
        std::fs::write(
            dir.join("a.pgm"),
            "P2\n# comment\n3 2\n255\n0 254 205\n254 254 254\n",
        )
        .unwrap();
        std::fs::write(
            dir.join("a.yaml"),
            "image: a.pgm\nresolution: 0.5\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        )
        .unwrap();
        let grid = load_occupancy_map(&dir.join("a.yaml")).unwrap();
        let occupied: Vec<bool> = [(0, 1), (1, 1), (2, 1), (0, 0), (1, 0), (2, 0)]
            .iter()
            .map(|&(i, j)| grid.is_occupied_cell(i, j))
            .collect();
        assert_eq!(occupied, [true, false, true, false, false, false]);
        std::fs::write(
            dir.join("n.yaml"),
            "image: a.pgm\nresolution: 0.5\norigin: [0, 0, 0]\nnegate: 1\n",
        )
        .unwrap();
        let negated = load_occupancy_map(&dir.join("n.yaml")).unwrap();
        assert!(!negated.is_occupied_cell(0, 1) && negated.is_occupied_cell(1, 1));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn bad_maps_are_refused_with_the_file_line_and_what_was_expected() {
        let dir = scratch("bad");
        std::fs::write(dir.join("ok.pgm"), "P2\n2 1\n255\n0 254\n").unwrap();
        std::fs::write(dir.join("short.pgm"), b"P5\n2 2\n255\n\x00\x00\x00").unwrap();
        std::fs::write(dir.join("junk.pgm"), "P3\n1 1\n255\n0 0 0\n").unwrap();
        let cases = [
            (
                "image: ok.pgm\nresolution: 0\norigin: [0, 0, 0]\n",
                "y.yaml:2:1: the resolution must be a positive",
            ),
            (
                "image: ok.pgm\nresolution: 0.1\norigin: [0, 0]\n",
                "y.yaml:3:1: expected three numbers",
            ),
            (
                "image: ok.pgm\nresolution: 0.1\norigin: [0, 0, 0.5]\n",
                "y.yaml:3:1: a rotated map",
            ),
            (
                "image: ok.pgm\norigin: [0, 0, 0]\n",
                "expected a `resolution:` line",
            ),
            (
                "image: ok.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nmode: scale\n",
                "y.yaml:4:1: expected `mode: trinary`",
            ),
            (
                "image: ok.pgm\nresolutoin: 0.1\n",
                "y.yaml:2:1: expected one of image",
            ),
            (
                "image: short.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n",
                "short.pgm: expected 2 × 2 pixels (4 bytes) after the header, found 3",
            ),
            (
                "image: junk.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n",
                "junk.pgm:1:1: expected a PGM image",
            ),
            (
                "image: none.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n",
                "none.pgm: cannot read",
            ),
        ];
        for (yaml, expected) in cases {
            let path = dir.join("y.yaml");
            std::fs::write(&path, yaml).unwrap();
            let message = load_occupancy_map(&path).unwrap_err().to_string();
            assert!(message.contains(expected), "{message:?} lacks {expected:?}");
        }
        std::fs::remove_dir_all(dir).unwrap();
    }
}
