//! Ray-based B-mode renderer for a linear probe.
//!
//! Per frame, in the spirit of the standard ray-based simulators (Burger 2013, Salehi 2015):
//! 1. **Geometry** (`scan`): each scanline is the line through one image column along the
//!    probe's +z. The skin entry of every column is found analytically (Newton on the skin
//!    surface); each structure's pieces are culled against the image slab and intersected with
//!    the scanlines *as intervals* (two quadratics per piece and column), then painted into a
//!    label buffer in priority order, together with the incidence cosine at each interface.
//!    Probe compression maps reference depth to image depth: soft tissue is strained (the
//!    superficial layers thin), rigid structures (arteries, cartilage, bone) are displaced
//!    without deforming, and the jugular vein is flattened along the beam by the local tissue
//!    displacement (it collapses under pressure; the carotid does not).
//! 2. **Echo** (`echo`): walking down each scanline, the pulse amplitude is attenuated by
//!    `exp(-alpha f dz)` both ways, reflected at interfaces by the impedance mismatch
//!    (weighted by the incidence cosine), and transmitted by `1 - r^2`; air and bone therefore
//!    shadow, fluid (low attenuation) enhances what lies behind it, and strong reflectors at
//!    air reverberate at multiples of their depth. Diffuse scattering comes from a scatterer
//!    field fixed in tissue coordinates: a hash of the quantised *reference* (undeformed,
//!    resting-anatomy) position gives presence, amplitude and phase of the scatterer in each
//!    cell, so the speckle moves with the tissue, changes when the probe moves out of plane,
//!    and is identical for identical inputs (no per-frame randomness).
//! 3. **Beamforming and display** (`psf`): the complex echo field is convolved with a
//!    separable Gaussian point-spread function (axial from the pulse length, lateral widening
//!    away from the transmit focus), its envelope is log-compressed over the dynamic range
//!    after time-gain compensation, and written as 8-bit gray.
//!
//! Simplifications (documented, deliberate): one elevation plane is sampled (the elevation
//! thickness is used by the goal slabs, not for partial-volume averaging); the depth axis
//! assumes 1540 m/s as scanners do; each scanline is an independent ray (no refraction).

mod echo;
mod psf;
mod scan;
mod scratch;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::error::PhantomError;
use crate::phantom::Phantom;

/// Linear probe and display settings. Defaults follow `shared/reference/facts.md` (L11-5 class
/// neck probe). Fields are SI with unit suffixes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProbeConfig {
    pub center_frequency_mhz: f64,
    pub elements: usize,
    pub pitch_m: f64,
    /// Imaging depth from the probe face.
    pub depth_m: f64,
    /// Elevation (slice) thickness at the face.
    pub elevation_m: f64,
    pub elevation_focus_m: f64,
    /// Transmit focus depth (lateral resolution is best there).
    pub lateral_focus_m: f64,
    /// Two-way pulse envelope, full width at half maximum (axial resolution).
    pub axial_resolution_m: f64,
    /// Lateral beam width at the focus, full width at half maximum.
    pub lateral_resolution_m: f64,
    /// Image columns (scanlines, along probe +x) and rows (depth, along +z).
    pub width_px: usize,
    pub height_px: usize,
    pub dynamic_range_db: f64,
    /// Overall receive gain.
    pub gain_db: f64,
    /// Time-gain compensation slope (round trip), dB per cm of depth.
    pub tgc_db_per_cm: f64,
    /// Largest gap between face and skin that the coupling gel bridges; beyond it a column
    /// sees air (no image), as when a probe edge lifts off a curved neck.
    pub gel_gap_m: f64,
    /// Size of the tissue-fixed scatterer cells.
    pub scatterer_cell_m: f64,
}

impl Default for ProbeConfig {
    fn default() -> Self {
        ProbeConfig {
            center_frequency_mhz: 7.5,
            elements: 128,
            pitch_m: 0.3e-3,
            depth_m: 0.05,
            elevation_m: 5e-3,
            elevation_focus_m: 18e-3,
            lateral_focus_m: 20e-3,
            axial_resolution_m: 0.5e-3,
            lateral_resolution_m: 0.8e-3,
            width_px: 256,
            height_px: 256,
            dynamic_range_db: 60.0,
            gain_db: 0.0,
            // ~1.0 dB/cm/MHz average attenuation of the neck's soft tissue at 7.5 MHz, both ways.
            tgc_db_per_cm: 15.0,
            gel_gap_m: 1.5e-3,
            scatterer_cell_m: 0.12e-3,
        }
    }
}

impl ProbeConfig {
    /// Aperture length along +x: elements x pitch (38.4 mm by default).
    pub fn aperture_m(&self) -> f64 {
        self.elements as f64 * self.pitch_m
    }

    /// Number of simulated scanlines: one per element position, as a linear array's
    /// beamformer forms them; the display interpolates them to `width_px` columns.
    pub fn scanlines(&self) -> usize {
        self.elements.min(self.width_px)
    }

    pub fn validate(&self) -> Result<(), PhantomError> {
        let bad = |what: &str, message: String| {
            Err(PhantomError::Config {
                what: format!("probe.{what}"),
                message,
            })
        };
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.center_frequency_mhz) || self.center_frequency_mhz > 30.0 {
            return bad(
                "center_frequency_mhz",
                format!("{} not in (0, 30]", self.center_frequency_mhz),
            );
        }
        if self.elements < 8 || !pos(self.pitch_m) || self.aperture_m() > 0.1 {
            return bad(
                "elements",
                "need >= 8 elements and an aperture <= 100 mm".into(),
            );
        }
        if !pos(self.depth_m) || self.depth_m > 0.15 {
            return bad("depth_m", format!("{} not in (0, 0.15]", self.depth_m));
        }
        if self.width_px < 16
            || self.height_px < 16
            || self.width_px > 2048
            || self.height_px > 2048
        {
            return bad(
                "width_px",
                "image size must be 16..=2048 in each direction".into(),
            );
        }
        if !(10.0..=120.0).contains(&self.dynamic_range_db) {
            return bad(
                "dynamic_range_db",
                format!("{} not in [10, 120]", self.dynamic_range_db),
            );
        }
        for (name, v) in [
            ("elevation_m", self.elevation_m),
            ("elevation_focus_m", self.elevation_focus_m),
            ("lateral_focus_m", self.lateral_focus_m),
            ("axial_resolution_m", self.axial_resolution_m),
            ("lateral_resolution_m", self.lateral_resolution_m),
            ("scatterer_cell_m", self.scatterer_cell_m),
        ] {
            if !pos(v) || v > 0.05 {
                return bad(name, format!("{v} not in (0, 0.05]"));
            }
        }
        if !self.gain_db.is_finite()
            || !self.tgc_db_per_cm.is_finite()
            || !(0.0..0.01).contains(&self.gel_gap_m)
        {
            return bad(
                "gain_db",
                "gain, TGC and gel gap must be finite (gel gap in [0, 10 mm))".into(),
            );
        }
        Ok(())
    }
}

/// An 8-bit grayscale image, row-major: `pixels[row * width + col]`; columns along probe +x,
/// rows along +z (depth).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

impl GrayImage {
    pub fn get(&self, col: usize, row: usize) -> u8 {
        self.pixels[row * self.width + col]
    }

    /// Mean gray value over a rectangle of columns `c0..c1` and rows `r0..r1` (clamped).
    pub fn mean(&self, c0: usize, c1: usize, r0: usize, r1: usize) -> f64 {
        let (c1, r1) = (c1.min(self.width), r1.min(self.height));
        let mut sum = 0u64;
        let mut n = 0u64;
        for r in r0..r1 {
            for c in c0..c1 {
                sum += self.get(c, r) as u64;
                n += 1;
            }
        }
        if n == 0 {
            0.0
        } else {
            sum as f64 / n as f64
        }
    }
}

/// Tissue labels of the rendered (deformed) image, row-major like [`GrayImage`]. Label
/// meanings come from the phantom's `anatomy().labels`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LabelImage {
    pub width: usize,
    pub height: usize,
    pub labels: Vec<u8>,
}

/// Renders B-mode frames of a phantom. Holds precomputed tables and scratch buffers, so one
/// renderer per image stream.
pub struct BModeRenderer {
    cfg: ProbeConfig,
    tables: psf::Tables,
    scratch: scratch::Scratch,
}

impl BModeRenderer {
    /// A renderer for `cfg` (validated: a bad configuration is an error naming the field).
    pub fn new(cfg: ProbeConfig) -> Result<BModeRenderer, PhantomError> {
        cfg.validate()?;
        let tables = psf::Tables::new(&cfg);
        let scratch = scratch::Scratch::new(&cfg, tables.pad);
        Ok(BModeRenderer {
            cfg,
            tables,
            scratch,
        })
    }

    pub fn config(&self) -> &ProbeConfig {
        &self.cfg
    }

    /// One frame. `probe_pose` is the probe TCP in the phantom frame (face centre, +z into the
    /// tissue, +x along the array). `indentation_m` is the tissue indentation at the face
    /// centre as the contact model reports it: the pose's own penetration into the resting
    /// skin counts, and `indentation_m` adds to it where it is larger, so a pose placed on the
    /// skin with `indentation_m = 2 mm` and a pose pressed 2 mm in render the same.
    pub fn render(
        &mut self,
        phantom: &Phantom,
        probe_pose: &Isometry3<f64>,
        indentation_m: f64,
        time_s: f64,
    ) -> GrayImage {
        scan::geometry(
            &self.cfg,
            &self.tables,
            &mut self.scratch,
            phantom,
            probe_pose,
            indentation_m,
            time_s,
        );
        echo::echo(&self.cfg, &self.tables, &mut self.scratch, phantom);
        psf::display(&self.cfg, &self.tables, &mut self.scratch)
    }

    /// Like [`BModeRenderer::render`], also returning the time spent in the geometry, echo and
    /// display stages (seconds), for profiling.
    pub fn render_profiled(
        &mut self,
        phantom: &Phantom,
        probe_pose: &Isometry3<f64>,
        indentation_m: f64,
        time_s: f64,
    ) -> (GrayImage, [f64; 3]) {
        let t0 = std::time::Instant::now();
        scan::geometry(
            &self.cfg,
            &self.tables,
            &mut self.scratch,
            phantom,
            probe_pose,
            indentation_m,
            time_s,
        );
        let t1 = std::time::Instant::now();
        echo::echo(&self.cfg, &self.tables, &mut self.scratch, phantom);
        let t2 = std::time::Instant::now();
        let img = psf::display(&self.cfg, &self.tables, &mut self.scratch);
        let t3 = std::time::Instant::now();
        (
            img,
            [
                (t1 - t0).as_secs_f64(),
                (t2 - t1).as_secs_f64(),
                (t3 - t2).as_secs_f64(),
            ],
        )
    }

    /// The tissue labels of the last rendered frame (after compression), row-major.
    pub fn last_labels(&self) -> LabelImage {
        let (w, h) = (self.cfg.width_px, self.cfg.height_px);
        let nw = self.scratch.w;
        let mut labels = vec![0u8; w * h];
        for j in 0..w {
            let src = ((j * nw) / w).min(nw - 1);
            for i in 0..h {
                labels[i * w + j] = self.scratch.labels[src * h + i];
            }
        }
        LabelImage {
            width: w,
            height: h,
            labels,
        }
    }

    /// Image depth (m) of row `row`'s centre and lateral position (m) of column `col`'s centre.
    pub fn pixel_position_m(&self, col: usize, row: usize) -> (f64, f64) {
        let w = self.cfg.width_px as f64;
        let x = ((col as f64 + 0.5) / w - 0.5) * self.cfg.aperture_m();
        let z = (row as f64 + 0.5) / self.cfg.height_px as f64 * self.cfg.depth_m;
        (x, z)
    }

    /// Column and row of a point given in probe coordinates (x lateral, z depth), if inside.
    pub fn pixel_of(&self, x_m: f64, z_m: f64) -> Option<(usize, usize)> {
        let c = ((x_m / self.cfg.aperture_m() + 0.5) * self.cfg.width_px as f64).floor();
        let r = (z_m / self.cfg.depth_m * self.cfg.height_px as f64).floor();
        if c < 0.0 || r < 0.0 || c >= self.cfg.width_px as f64 || r >= self.cfg.height_px as f64 {
            None
        } else {
            Some((c as usize, r as usize))
        }
    }
}
