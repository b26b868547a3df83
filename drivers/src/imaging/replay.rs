//! Replay of a recorded clip as a [`FrameSource`], so recorded scans can be re-run through the
//! loop with their own time stamps.
//!
//! # Clip format
//!
//! A clip is a directory:
//!
//! ```text
//! clip/
//!   frames.csv          one row per frame, in capture order
//!   frames/000000.png   the images (any name; paths are relative to the clip directory)
//!   frames/000001.png
//!   ...
//! ```
//!
//! `frames.csv` is comma-separated with a header row. Required columns: `time_s` (capture time in
//! seconds from the start of the recording, strictly increasing) and either `file` (the image
//! path relative to the clip directory) or `index` (then the image is `frames/{index:06}.png`).
//! Other columns — a dataset's probe pose, wrench, goal flags — are allowed and ignored here.
//! Blank lines and lines starting with `#` are skipped. No quoting: fields must not contain
//! commas.
//!
//! Images are PNG, all of one size; 8- or 16-bit gray, gray+alpha, RGB, RGBA or palette images
//! are accepted and reduced to 8-bit luma. Everything is validated when the clip is opened
//! (the CSV completely, every PNG header); pixel data is decoded when a frame is first shown.
//! Errors name the file, the line and the field.
//!
//! # Timing
//!
//! The clip plays against the loop's clock: clip time 0 is loop time `start_s`, and each frame's
//! time stamp is `start_s + time_s`. `latest()` is the newest frame whose time has come; after the
//! last frame (plus one typical frame period) the source reports [`CaptureError::ClipEnded`], and
//! a gap in the recording longer than the pipeline's `max_frame_age_s` shows as a missing stream.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use controllers::Clock;

use super::pipeline::{CaptureError, FrameSource, PixelFormat, RawFrame};

/// One frame of a clip.
#[derive(Clone, Debug, PartialEq)]
pub struct ClipFrame {
    pub time_s: f64,
    pub path: PathBuf,
    /// CSV line it came from (1-based), for messages.
    pub line: usize,
}

/// A validated clip.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayClip {
    dir: PathBuf,
    frames: Vec<ClipFrame>,
    width: usize,
    height: usize,
}

fn clip_err(path: &Path, detail: impl Into<String>) -> CaptureError {
    CaptureError::Clip {
        path: path.display().to_string(),
        detail: detail.into(),
    }
}

/// Reads a PNG's header: (width, height).
fn png_size(path: &Path) -> Result<(usize, usize), CaptureError> {
    let file = File::open(path).map_err(|e| clip_err(path, format!("cannot open image: {e}")))?;
    let decoder = png::Decoder::new(BufReader::new(file));
    let reader = decoder
        .read_info()
        .map_err(|e| clip_err(path, format!("not a readable PNG: {e}")))?;
    let info = reader.info();
    Ok((info.width as usize, info.height as usize))
}

/// Decodes a PNG to 8-bit luma.
pub fn decode_png_gray(path: &Path) -> Result<(usize, usize, Vec<u8>), CaptureError> {
    let file = File::open(path).map_err(|e| clip_err(path, format!("cannot open image: {e}")))?;
    let mut decoder = png::Decoder::new(BufReader::new(file));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder
        .read_info()
        .map_err(|e| clip_err(path, format!("not a readable PNG: {e}")))?;
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| clip_err(path, format!("cannot decode PNG: {e}")))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let px = w * h;
    let data = &buf[..info.buffer_size()];
    let gray: Vec<u8> = match info.color_type {
        png::ColorType::Grayscale => data[..px].to_vec(),
        png::ColorType::GrayscaleAlpha => data.chunks_exact(2).map(|p| p[0]).collect(),
        png::ColorType::Rgb => {
            let raw = RawFrame {
                time_s: 0.0,
                sequence: 0,
                width: w,
                height: h,
                format: PixelFormat::Rgb8,
                data: data.to_vec(),
            };
            super::pipeline::to_gray(&raw, None)?.2
        }
        png::ColorType::Rgba => {
            let rgb: Vec<u8> = data
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect();
            let raw = RawFrame {
                time_s: 0.0,
                sequence: 0,
                width: w,
                height: h,
                format: PixelFormat::Rgb8,
                data: rgb,
            };
            super::pipeline::to_gray(&raw, None)?.2
        }
        png::ColorType::Indexed => {
            return Err(clip_err(
                path,
                "palette image was not expanded by the decoder",
            ))
        }
    };
    if gray.len() != px {
        return Err(clip_err(
            path,
            format!("decoded {} pixels, expected {w}x{h}", gray.len()),
        ));
    }
    Ok((w, h, gray))
}

impl ReplayClip {
    /// Opens and validates the clip in `dir`.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, CaptureError> {
        let dir = dir.as_ref().to_path_buf();
        let csv_path = dir.join("frames.csv");
        let text = std::fs::read_to_string(&csv_path).map_err(|e| {
            clip_err(
                &csv_path,
                format!("cannot read ({e}); a clip needs frames.csv with columns time_s and file (or index)"),
            )
        })?;
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let (header_line, header) = lines.next().ok_or_else(|| {
            clip_err(
                &csv_path,
                "empty: expected a header row with time_s and file",
            )
        })?;
        if header.contains('"') {
            return Err(clip_err(
                &csv_path,
                format!("line {header_line}: quoted fields are not supported"),
            ));
        }
        let columns: Vec<&str> = header.split(',').map(str::trim).collect();
        let col = |name: &str| columns.iter().position(|c| *c == name);
        let time_col = col("time_s").ok_or_else(|| {
            clip_err(
                &csv_path,
                format!(
                    "line {header_line}: no time_s column (columns: {})",
                    columns.join(", ")
                ),
            )
        })?;
        let file_col = col("file");
        let index_col = col("index");
        if file_col.is_none() && index_col.is_none() {
            return Err(clip_err(
                &csv_path,
                format!(
                    "line {header_line}: needs a file or an index column (columns: {})",
                    columns.join(", ")
                ),
            ));
        }
        let mut frames = Vec::new();
        for (line_no, line) in lines {
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            if fields.len() != columns.len() {
                return Err(clip_err(
                    &csv_path,
                    format!(
                        "line {line_no}: {} fields, the header has {}",
                        fields.len(),
                        columns.len()
                    ),
                ));
            }
            let t: f64 = fields[time_col].parse().map_err(|_| {
                clip_err(
                    &csv_path,
                    format!(
                        "line {line_no}: time_s \"{}\" is not a number",
                        fields[time_col]
                    ),
                )
            })?;
            if !t.is_finite() {
                return Err(clip_err(
                    &csv_path,
                    format!("line {line_no}: time_s {t} is not finite"),
                ));
            }
            if let Some(prev) = frames.last().map(|f: &ClipFrame| f.time_s) {
                if t <= prev {
                    return Err(clip_err(
                        &csv_path,
                        format!(
                            "line {line_no}: time_s {t} is not after the previous frame's {prev}"
                        ),
                    ));
                }
            }
            let rel = match file_col {
                Some(c) => PathBuf::from(fields[c]),
                None => {
                    let c = index_col.unwrap_or(0);
                    let idx: u64 = fields[c].parse().map_err(|_| {
                        clip_err(
                            &csv_path,
                            format!(
                                "line {line_no}: index \"{}\" is not a frame number",
                                fields[c]
                            ),
                        )
                    })?;
                    PathBuf::from(format!("frames/{idx:06}.png"))
                }
            };
            if rel.is_absolute()
                || rel
                    .components()
                    .any(|c| c == std::path::Component::ParentDir)
            {
                return Err(clip_err(
                    &csv_path,
                    format!(
                        "line {line_no}: image path {} must stay inside the clip directory",
                        rel.display()
                    ),
                ));
            }
            let path = dir.join(&rel);
            if !path.is_file() {
                return Err(clip_err(
                    &csv_path,
                    format!("line {line_no}: image {} does not exist", path.display()),
                ));
            }
            frames.push(ClipFrame {
                time_s: t,
                path,
                line: line_no,
            });
        }
        let first = frames
            .first()
            .ok_or_else(|| clip_err(&csv_path, "no frames listed"))?;
        let (width, height) = png_size(&first.path)?;
        for f in &frames[1..] {
            let (w, h) = png_size(&f.path)?;
            if (w, h) != (width, height) {
                return Err(clip_err(
                    &f.path,
                    format!(
                        "is {w}x{h}, but the clip's first frame is {width}x{height} (frames.csv line {})",
                        f.line
                    ),
                ));
            }
        }
        Ok(Self {
            dir,
            frames,
            width,
            height,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn frames(&self) -> &[ClipFrame] {
        &self.frames
    }

    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Recording length, first to last frame.
    pub fn duration_s(&self) -> f64 {
        match (self.frames.first(), self.frames.last()) {
            (Some(a), Some(b)) => b.time_s - a.time_s,
            _ => 0.0,
        }
    }

    /// Median spacing of the frames (the recording's frame period).
    pub fn typical_period_s(&self) -> f64 {
        let mut d: Vec<f64> = self
            .frames
            .windows(2)
            .map(|w| w[1].time_s - w[0].time_s)
            .collect();
        if d.is_empty() {
            return 0.0;
        }
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    }
}

/// A clip played against a clock.
pub struct ReplaySource<C> {
    clip: ReplayClip,
    clock: C,
    start_s: f64,
    cache: Option<(usize, Vec<u8>)>,
}

impl<C: Clock> ReplaySource<C> {
    /// Clip time 0 plays at loop time `start_s`.
    pub fn new(clip: ReplayClip, clock: C, start_s: f64) -> Self {
        Self {
            clip,
            clock,
            start_s,
            cache: None,
        }
    }

    /// Starts the clip now.
    pub fn starting_now(clip: ReplayClip, clock: C) -> Self {
        let now = clock.now_s();
        Self::new(clip, clock, now)
    }

    pub fn clip(&self) -> &ReplayClip {
        &self.clip
    }
}

impl<C: Clock> FrameSource for ReplaySource<C> {
    fn latest(&mut self) -> Result<Option<RawFrame>, CaptureError> {
        let clip_t = self.clock.now_s() - self.start_s;
        let frames = &self.clip.frames;
        // Newest frame whose time has come.
        let n = frames.partition_point(|f| f.time_s <= clip_t + 1e-12);
        if n == 0 {
            return Ok(None);
        }
        let idx = n - 1;
        let last = frames.len() - 1;
        if idx == last {
            let grace = self.clip.typical_period_s().max(1e-3) * 1.5;
            if clip_t > frames[last].time_s + grace {
                return Err(CaptureError::ClipEnded {
                    last_s: self.start_s + frames[last].time_s,
                });
            }
        }
        let data = match &self.cache {
            Some((i, d)) if *i == idx => d.clone(),
            _ => {
                let (w, h, d) = decode_png_gray(&frames[idx].path)?;
                if (w, h) != self.clip.size() {
                    return Err(clip_err(
                        &frames[idx].path,
                        format!("decoded as {w}x{h}, expected {:?}", self.clip.size()),
                    ));
                }
                self.cache = Some((idx, d.clone()));
                d
            }
        };
        Ok(Some(RawFrame {
            time_s: self.start_s + frames[idx].time_s,
            sequence: idx as u64 + 1,
            width: self.clip.width,
            height: self.clip.height,
            format: PixelFormat::Gray8,
            data,
        }))
    }

    fn describe(&self) -> String {
        format!("replay of {}", self.clip.dir.join("frames.csv").display())
    }
}

/// Records frames as a clip in the format above (for re-running a capture session, and tests).
pub struct ClipWriter {
    dir: PathBuf,
    csv: std::io::BufWriter<File>,
    count: u64,
    last_time_s: Option<f64>,
}

impl ClipWriter {
    /// Creates `dir` (and `dir/frames`); refuses to overwrite an existing `frames.csv`.
    pub fn create(dir: impl AsRef<Path>) -> Result<Self, CaptureError> {
        use std::io::Write;
        let dir = dir.as_ref().to_path_buf();
        let frames_dir = dir.join("frames");
        std::fs::create_dir_all(&frames_dir)
            .map_err(|e| clip_err(&frames_dir, format!("cannot create: {e}")))?;
        let csv_path = dir.join("frames.csv");
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&csv_path)
            .map_err(|e| clip_err(&csv_path, format!("cannot create: {e}")))?;
        let mut csv = std::io::BufWriter::new(file);
        writeln!(csv, "index,time_s,file").map_err(|e| clip_err(&csv_path, e.to_string()))?;
        Ok(Self {
            dir,
            csv,
            count: 0,
            last_time_s: None,
        })
    }

    /// Appends one frame; its `time_s` must increase. Returns the frame's file.
    pub fn push(&mut self, frame: &controllers::Frame) -> Result<PathBuf, CaptureError> {
        use std::io::Write;
        if let Some(prev) = self.last_time_s {
            if frame.time_s <= prev {
                return Err(CaptureError::TimeBackwards {
                    time_s: frame.time_s,
                    previous_s: prev,
                });
            }
        }
        if frame.pixels.len() != frame.width * frame.height {
            return Err(CaptureError::BadSize {
                width: frame.width,
                height: frame.height,
                format: PixelFormat::Gray8,
                got: frame.pixels.len(),
                expected: frame.width * frame.height,
            });
        }
        let rel = format!("frames/{:06}.png", self.count);
        let path = self.dir.join(&rel);
        let file =
            File::create(&path).map_err(|e| clip_err(&path, format!("cannot create: {e}")))?;
        let mut enc = png::Encoder::new(
            std::io::BufWriter::new(file),
            frame.width as u32,
            frame.height as u32,
        );
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc
            .write_header()
            .map_err(|e| clip_err(&path, e.to_string()))?;
        w.write_image_data(&frame.pixels)
            .map_err(|e| clip_err(&path, e.to_string()))?;
        w.finish().map_err(|e| clip_err(&path, e.to_string()))?;
        writeln!(self.csv, "{},{},{}", self.count, frame.time_s, rel)
            .map_err(|e| clip_err(&self.dir.join("frames.csv"), e.to_string()))?;
        self.count += 1;
        self.last_time_s = Some(frame.time_s);
        Ok(path)
    }

    /// Flushes the CSV index so far (a recording session calls it every second, so a power cut
    /// loses at most that much of the index; each PNG is complete once `push` returns).
    pub fn flush(&mut self) -> Result<(), CaptureError> {
        use std::io::Write;
        self.csv
            .flush()
            .map_err(|e| clip_err(&self.dir.join("frames.csv"), e.to_string()))
    }

    /// Flushes the CSV.
    pub fn finish(mut self) -> Result<PathBuf, CaptureError> {
        use std::io::Write;
        self.csv
            .flush()
            .map_err(|e| clip_err(&self.dir.join("frames.csv"), e.to_string()))?;
        Ok(self.dir)
    }
}
