//! A scene written out as complete, commented TOML (`smfcouple scene show`):
//! every field, in the order of the scene's structs, with a comment saying
//! what it is and its unit; optional fields and sections that are absent
//! are written commented out with an example value, so a user can start a
//! scene file from a preset and switch them on.
//!
//! The comments live in one table here; a test checks that it names every
//! field the scene serializes, so a new field cannot go undocumented.

use super::scene::{Scene, SceneError};

/// One line of the documented layout.
enum Doc {
    /// A `[section]` header; `optional` sections may be absent.
    Section {
        name: &'static str,
        doc: &'static str,
        optional: bool,
    },
    /// A key of the current section (top level before the first section).
    /// `example` is written, commented out, when the key is absent.
    Key {
        name: &'static str,
        doc: &'static str,
        example: Option<&'static str>,
    },
}

const fn key(name: &'static str, doc: &'static str) -> Doc {
    Doc::Key {
        name,
        doc,
        example: None,
    }
}

const fn opt(name: &'static str, doc: &'static str, example: &'static str) -> Doc {
    Doc::Key {
        name,
        doc,
        example: Some(example),
    }
}

const fn section(name: &'static str, doc: &'static str) -> Doc {
    Doc::Section {
        name,
        doc,
        optional: false,
    }
}

const fn opt_section(name: &'static str, doc: &'static str) -> Doc {
    Doc::Section {
        name,
        doc,
        optional: true,
    }
}

/// The layout: the fields of `Scene` and its parts, in their order.
const LAYOUT: &[Doc] = &[
    key("name", "A short label (also the FITS key SCENE)."),
    key(
        "size",
        "Image side, pixels (a power of two; also the FFT grid).",
    ),
    key("sampling", "λ/D on the image, pixels."),
    key(
        "obstruction",
        "Central obstruction, fraction of the pupil diameter.",
    ),
    key("frame_period", "Frame period (= exposure time), seconds."),
    key(
        "start_date",
        "UTC start of the sequence, YYYY-MM-DDThh:mm:ss (the base of DATE-OBS).",
    ),
    key(
        "field_rotation",
        "Field rotation of the asterism relative to the sky, degrees per second.",
    ),
    key(
        "fiber_start",
        "Science-fiber (stage) position at the start (t 0 s), pixels, 0-based.",
    ),
    key("drift", "Star drift on the image, pixels per second."),
    section("turbulence", "Turbulence and AO."),
    key(
        "d_over_r0",
        "Telescope diameter over the Fried parameter, AO off.",
    ),
    opt(
        "d_over_r0_ao",
        "D/r0′ of the paper's AO model (r0 → r0′); absent: AO off.",
        "2.0",
    ),
    key(
        "ao_tilt_gain",
        "Fraction of the residual tilt the AO's own tip/tilt loop removes (0..1).",
    ),
    key("l0_over_d", "Outer scale over the telescope diameter."),
    key(
        "wind",
        "Frozen-flow wind, pupil-grid pixels per frame (scaled with the frame period).",
    ),
    key(
        "screen_size",
        "Side of the periodic turbulence screen, pupil-grid pixels.",
    ),
    key(
        "subharmonics",
        "Add the low-order subharmonics to the FFT screen.",
    ),
    opt(
        "fourier_actuators",
        "Fourier-filter AO instead of r0 → r0′: actuators across the pupil; absent: not used.",
        "40.0",
    ),
    opt(
        "boiling_time",
        "Decorrelation time of the turbulence besides frozen flow, seconds; absent: pure frozen flow.",
        "0.5",
    ),
    key(
        "ao_model",
        "The AO residual: \"paper\" (r0 → r0′ with d_over_r0_ao, ao_tilt_gain) or \"fourier\" (the AO loop of [turbulence.fourier]).",
    ),
    opt(
        "exposure_step",
        "Exposure averaging: sub-steps of at most this many seconds per frame; absent: one sample per frame (paper), 0.0125 s (fourier).",
        "0.0125",
    ),
    section(
        "turbulence.fourier",
        "The AO loop of the Fourier model (fitting error, servo lag, WFS noise, aliasing).",
    ),
    key(
        "actuators",
        "Actuators (and subapertures) across the pupil; the control radius is actuators/2 λ/D; 0: no correction.",
    ),
    key("wfs_rate", "Wavefront-sensor frame rate, Hz."),
    key(
        "loop_delay",
        "Total loop delay (integration, read-out, computation), WFS frames.",
    ),
    key("loop_gain", "Integrator gain (the loop must be stable)."),
    key(
        "guide_photons",
        "Guide-star photons per subaperture per WFS frame (inf: no noise).",
    ),
    key("wfs_read_noise", "WFS read noise, electrons rms per pixel."),
    key(
        "wfs_pixels",
        "WFS pixels per subaperture used in the centroid.",
    ),
    key("aliasing", "Include the WFS aliasing."),
    section(
        "turbulence.fourier.tip_tilt",
        "The tip/tilt loop that sets the image motion.",
    ),
    key(
        "enabled",
        "Whether it runs; false: the image moves with the high-order residual's own tilt.",
    ),
    key("rate", "Loop rate, Hz."),
    key("gain", "Integrator gain."),
    key("delay", "Total delay, loop frames (1 to 8)."),
    key(
        "vibrations",
        "Vibration lines, each an inline table of frequency (Hz), amplitude (λ/D rms along its axis) and angle (degrees from +x).",
    ),
    section("star", "The target star."),
    key(
        "position",
        "Position on the image at the start (t 0 s), pixels, 0-based.",
    ),
    key("flux", "Total flux, ADU per frame."),
    opt_section(
        "companion",
        "A companion of the target (same turbulence); absent: a single star.",
    ),
    key("separation", "Separation from the target, pixels."),
    key(
        "position_angle",
        "Position angle, degrees from +x towards +y.",
    ),
    key("flux_ratio", "Companion flux over the target's flux."),
    section("references", "The three back-illuminated reference fibers."),
    key(
        "circumradius",
        "Distance of each spot from the triangle centre, pixels.",
    ),
    key(
        "rotation",
        "Angle of the first vertex, degrees from +x towards +y.",
    ),
    key("flux", "Flux of each spot, ADU per frame."),
    key(
        "aberration_rms",
        "Static aberration of each spot, rad rms (piston and tilt removed).",
    ),
    key(
        "seed",
        "Seed of the first spot's aberration screen (the others: +1, +2).",
    ),
    key(
        "offset",
        "The science fiber sits at the triangle centre plus this offset, pixels.",
    ),
    key(
        "grid",
        "Side of each spot's FFT grid (same λ/D sampling), samples.",
    ),
    section("stage", "The fiber stage."),
    key(
        "max_speed",
        "Maximum speed, pixels per second (vector norm).",
    ),
    key(
        "max_accel",
        "Maximum acceleration, pixels per second² (vector norm); 0: unlimited.",
    ),
    key(
        "static_friction",
        "Commanded speeds below this do not move the stage, pixels per second; 0: no friction.",
    ),
    key(
        "travel_min",
        "Travel range, pixels: the fiber stays within [travel_min, travel_max] on both axes.",
    ),
    key("travel_max", "Upper end of the travel range, pixels."),
    section("detector", "The acquisition camera's detector."),
    key("bias", "Constant offset added to every pixel, ADU."),
    key("read_noise", "Gaussian read noise, ADU rms."),
    key("photon_noise", "Poisson photon noise on the signal."),
    key(
        "gain",
        "Electrons per ADU (photon noise acts on signal × gain electrons).",
    ),
    key("hot_pixels", "Number of hot pixels."),
    key("hot_seed", "Seed of the hot-pixel map."),
    key(
        "hot_min",
        "Hot-pixel excess, ADU: drawn uniformly in [hot_min, hot_max].",
    ),
    key("hot_max", "Upper end of the hot-pixel excess, ADU."),
    key(
        "saturation",
        "Saturation level, ADU (pixels are clipped to [0, saturation]).",
    ),
    opt_section(
        "tip_tilt",
        "A fast tip/tilt mirror on the star (paper §2); absent: off.",
    ),
    key("gain", "Fraction of the screen's tilt removed (0..1)."),
    opt_section(
        "bands",
        "The camera's and the science fiber's bands when they differ; absent: one band.",
    ),
    key(
        "camera",
        "Centre of the acquisition camera's band, µm (the band of sampling and D/r0).",
    ),
    key(
        "science",
        "Centre of the science fiber's band, µm (the band of the MFD and of η, R).",
    ),
    key(
        "telescope_diameter",
        "Telescope diameter, m (with the camera band, the pixel scale).",
    ),
    opt_section(
        "bands.refraction",
        "Differential refraction between the bands; absent: none.",
    ),
    key("zenith_angle", "Zenith angle at the start, degrees."),
    key("zenith_rate", "Its rate of change, degrees per second."),
    key(
        "direction",
        "Direction of the zenith on the image, degrees from +x towards +y.",
    ),
    key("pressure", "Air pressure, hPa."),
    key("temperature", "Air temperature, °C."),
    key(
        "adc_residual",
        "Fraction of the refraction an atmospheric dispersion corrector leaves (1: none).",
    ),
    opt_section(
        "sky_rotation",
        "The sky turning against the instrument: the stars turn about a centre, the reference and science fibers stay; absent: no rotation.",
    ),
    key(
        "centre",
        "The detector point the sky turns about (the rotator's axis), pixels, 0-based.",
    ),
    key(
        "rate",
        "A fixed rotation rate, degrees per second (used when no site is given).",
    ),
    key(
        "residual",
        "Fraction of the rotation a derotator leaves (1: no derotator).",
    ),
    opt_section(
        "sky_rotation.site",
        "The parallactic angle's change from the site and the target; absent: the fixed rate.",
    ),
    key("latitude", "Site latitude, degrees (north positive)."),
    key("declination", "Target declination, degrees."),
    key(
        "hour_angle",
        "Target hour angle at the start, hours (negative: east of the meridian).",
    ),
    opt_section(
        "science_offset",
        "Where the fiber couples best against the camera's centroid (non-common-path aberrations, refraction); absent: none.",
    ),
    key("ncpa", "The static offset, λ/D of the camera's image."),
    key("drift", "Its drift, λ/D per hour."),
    opt_section(
        "receiver",
        "The receiver that measures the flux injected into the science fiber (photodiode, exposure meter); absent: none.",
    ),
    key(
        "rate",
        "Readings per second (each integrates 1/rate seconds, back to back).",
    ),
    key("mfd", "The fiber's mode-field diameter, camera pixels."),
    key(
        "throughput",
        "Detected electrons per ADU of the camera's flux injected into the fiber.",
    ),
    key(
        "background",
        "Background (sky, dark, thermal), electrons per second.",
    ),
    key("read_noise", "Read noise, electrons rms per reading."),
    opt(
        "snr",
        "If set, the throughput giving this signal-to-noise per reading when the star couples at an η of 0.5; absent: throughput as set.",
        "10.0",
    ),
];

/// A TOML value on one line: points as inline tables `{ x = …, y = … }`.
fn inline(v: &toml::Value) -> String {
    match v {
        toml::Value::Table(t) => {
            let parts: Vec<String> = t
                .iter()
                .map(|(k, v)| format!("{k} = {}", inline(v)))
                .collect();
            format!("{{ {} }}", parts.join(", "))
        }
        other => other.to_string(),
    }
}

/// `scene` as complete TOML with a comment on every field (see the module
/// header). Parsing the text gives `scene` back.
pub fn commented_toml(scene: &Scene) -> Result<String, SceneError> {
    let value = toml::Value::try_from(scene).map_err(|e| SceneError::Parse {
        source_name: scene.name.clone(),
        message: e.to_string(),
    })?;
    let root = value.as_table().cloned().unwrap_or_default();
    let mut out = format!(
        "# smfcouple scene `{}`: every field, with its unit. Lengths are image\n\
         # pixels, angles degrees, times seconds. Missing keys take the\n\
         # defaults of the `single` preset; unknown keys are refused.\n\
         # Commented-out lines are optional fields left out here: remove the\n\
         # `# ` to switch one on.\n\n",
        scene.name
    );
    // The current section's table, and whether it is absent (optional).
    let mut table = Some(root.clone());
    let mut absent = false;
    for d in LAYOUT {
        match d {
            Doc::Section {
                name,
                doc,
                optional,
            } => {
                let t = lookup(&root, name).cloned();
                absent = *optional && t.is_none();
                out.push_str(&format!("\n# {doc}\n"));
                out.push_str(&format!("{}[{name}]\n", if absent { "# " } else { "" }));
                table = t;
            }
            Doc::Key { name, doc, example } => {
                out.push_str(&format!("# {doc}\n"));
                match table.as_ref().and_then(|t| t.get(*name)) {
                    Some(v) if !absent => out.push_str(&format!("{name} = {}\n", inline(v))),
                    _ => {
                        // An absent optional section is written with the
                        // defaults of its fields, commented out.
                        let shown = match (example, absent) {
                            (Some(e), _) => e.to_string(),
                            (None, true) => absent_default(d, &out),
                            (None, false) => continue,
                        };
                        out.push_str(&format!("# {name} = {shown}\n"));
                    }
                }
            }
        }
    }
    Ok(out)
}

/// The table at a dotted section path (`turbulence.fourier`).
fn lookup<'a>(root: &'a toml::Table, path: &str) -> Option<&'a toml::Table> {
    let mut t = root;
    for part in path.split('.') {
        t = t.get(part)?.as_table()?;
    }
    Some(t)
}

/// The default value of a key of an absent optional section, from the
/// section's own `Default` (the section is the last header in `out`).
fn absent_default(d: &Doc, out: &str) -> String {
    let Doc::Key { name, .. } = d else {
        return String::new();
    };
    let section = out
        .rsplit("[")
        .next()
        .and_then(|s| s.split(']').next())
        .unwrap_or_default();
    let defaults = match section {
        "companion" => toml::Value::try_from(super::scene::Companion::default()).ok(),
        "tip_tilt" => toml::Value::try_from(super::scene::TipTilt::default()).ok(),
        "bands" => toml::Value::try_from(super::refraction::Bands::default()).ok(),
        "bands.refraction" => toml::Value::try_from(super::refraction::Refraction::default()).ok(),
        "sky_rotation" => toml::Value::try_from(super::rotation::SkyRotation::default()).ok(),
        "sky_rotation.site" => toml::Value::try_from(super::rotation::Site::default()).ok(),
        "science_offset" => toml::Value::try_from(super::scene::ScienceOffset::default()).ok(),
        "receiver" => toml::Value::try_from(super::receiver::ReceiverParams::default()).ok(),
        _ => None,
    };
    defaults
        .as_ref()
        .and_then(|t| t.get(*name))
        .map(inline)
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scene::{Companion, PRESETS, TipTilt};

    /// Every leaf of a serialized scene, as `section.key` (points are
    /// leaves).
    fn leaves(v: &toml::Value, prefix: &str, out: &mut Vec<String>) {
        if let Some(t) = v.as_table() {
            let is_point = t.len() == 2 && t.contains_key("x") && t.contains_key("y");
            if !is_point || prefix.is_empty() {
                for (k, v) in t {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    leaves(v, &p, out);
                }
                return;
            }
        }
        out.push(prefix.to_string());
    }

    fn documented() -> Vec<String> {
        let mut section = String::new();
        let mut out = Vec::new();
        for d in LAYOUT {
            match d {
                Doc::Section { name, .. } => section = name.to_string(),
                Doc::Key { name, .. } if section.is_empty() => out.push(name.to_string()),
                Doc::Key { name, .. } => out.push(format!("{section}.{name}")),
            }
        }
        out
    }

    #[test]
    fn every_field_has_a_comment() {
        // A scene with every optional field set serializes every field.
        let mut full = Scene::preset("binary").unwrap();
        full.tip_tilt = Some(TipTilt::default());
        full.turbulence.fourier_actuators = Some(40.0);
        full.turbulence.boiling_time = Some(0.5);
        full.turbulence.exposure_step = Some(0.01);
        full.bands = Some(crate::sim::refraction::Bands {
            refraction: Some(Default::default()),
            ..Default::default()
        });
        full.sky_rotation = Some(crate::sim::rotation::SkyRotation {
            site: Some(Default::default()),
            ..Default::default()
        });
        full.science_offset = Some(Default::default());
        full.receiver = Some(crate::sim::receiver::ReceiverParams {
            snr: Some(10.0),
            ..Default::default()
        });
        let mut fields = Vec::new();
        leaves(&toml::Value::try_from(&full).unwrap(), "", &mut fields);
        let mut docs = documented();
        fields.sort();
        docs.sort();
        assert_eq!(fields, docs);
    }

    #[test]
    fn the_text_reads_back_as_the_preset() {
        for name in PRESETS {
            let scene = Scene::preset(name).unwrap();
            let text = commented_toml(&scene).unwrap();
            assert_eq!(Scene::from_toml_str(&text).unwrap(), scene, "{name}");
            // Every key line follows a comment.
            let lines: Vec<&str> = text.lines().collect();
            for (i, l) in lines.iter().enumerate() {
                if l.contains(" = ") && !l.starts_with("# ") {
                    assert!(lines[i - 1].starts_with("# "), "{name}: {l}");
                }
            }
        }
    }

    #[test]
    fn uncommenting_switches_the_optional_fields_on() {
        let text = commented_toml(&Scene::preset("single").unwrap()).unwrap();
        assert!(text.contains("# [companion]\n"), "{text}");
        let on: String = text
            .lines()
            .map(|l| match l.strip_prefix("# ") {
                Some(rest) if rest.starts_with('[') || rest.contains(" = ") => rest,
                _ => l,
            })
            .collect::<Vec<_>>()
            .join("\n");
        let scene = Scene::from_toml_str(&on).unwrap();
        assert_eq!(scene.companion, Some(Companion::default()));
        assert_eq!(scene.tip_tilt, Some(TipTilt::default()));
        assert_eq!(scene.turbulence.fourier_actuators, Some(40.0));
        assert_eq!(scene.turbulence.boiling_time, Some(0.5));
        assert_eq!(scene.turbulence.exposure_step, Some(0.0125));
        let bands = scene.bands.expect("bands switched on");
        assert_eq!(bands.refraction, Some(Default::default()));
        assert_eq!(
            scene.sky_rotation.and_then(|r| r.site),
            Some(crate::sim::rotation::Site::default())
        );
        assert_eq!(scene.science_offset, Some(Default::default()));
        let rc = scene.receiver.expect("receiver switched on");
        assert_eq!(rc.snr, Some(10.0));
    }
}
