//! `--frames DIR`: every new B-mode and Doppler frame the probe delivered,
//! as PNG, so a person can look at what the skills saw; with `--labels`,
//! the B-mode frames with their true lumen masks (`NAME_lumen.png`) and
//! their columns' coupling (`NAME_coupling.png`, one row, 255 coupled) from
//! the in-process simulator, and on a phantom with a tumour its mask
//! (`NAME_tumor.png`, labelled as the lumen's), for training and scoring a
//! segmentation and a coupling classifier (issue 18).

use std::io::BufWriter;
use std::path::{Path, PathBuf};

use sonotree_drivers::sim::SimWorld;
use sonotree_engine::value::Image;
use sonotree_skills::Rig;

pub struct FrameDump {
    dir: PathBuf,
    /// Write a frame at most this often, s (0: every frame).
    every_s: f64,
    next_s: f64,
    /// B-mode frames with their lumen masks, from the simulator's truth.
    labels: bool,
    last_bmode: Option<u64>,
    last_doppler: Option<u64>,
    pub written: usize,
}

impl FrameDump {
    pub fn new(dir: &Path, every_s: f64, labels: bool) -> std::io::Result<FrameDump> {
        std::fs::create_dir_all(dir)?;
        Ok(FrameDump {
            dir: dir.to_path_buf(),
            every_s,
            next_s: f64::NEG_INFINITY,
            labels,
            last_bmode: None,
            last_doppler: None,
            written: 0,
        })
    }

    /// Write the frames that are new since the last call (and due, with
    /// `every_s`). Missing or silent streams are skipped: the guards, not
    /// the dump, deal with them. Labels need the simulator in this process.
    pub fn capture(&mut self, rig: &mut Rig, t_s: f64) -> std::io::Result<()> {
        if t_s + 1e-9 < self.next_s {
            return Ok(());
        }
        let before = self.written;
        if self.labels {
            self.capture_labelled(rig, t_s)?;
        } else {
            self.capture_frames(rig, t_s)?;
        }
        if self.written > before {
            self.next_s = t_s + self.every_s;
        }
        Ok(())
    }

    fn capture_frames(&mut self, rig: &mut Rig, t_s: f64) -> std::io::Result<()> {
        let Some(probe) = rig.drivers.probe() else { return Ok(()) };
        if let Ok(f) = probe.latest_bmode()
            && self.last_bmode != Some(f.stamp.seq)
        {
            self.last_bmode = Some(f.stamp.seq);
            let name = format!("bmode_{:06}_t{:08.3}.png", f.stamp.seq, t_s);
            write_png(&f.image, &self.dir.join(name))?;
            self.written += 1;
        }
        if let Ok(f) = probe.latest_doppler()
            && self.last_doppler != Some(f.stamp.seq)
        {
            self.last_doppler = Some(f.stamp.seq);
            let name = format!("doppler_{:06}_t{:08.3}.png", f.stamp.seq, t_s);
            write_png(&f.image, &self.dir.join(name))?;
            self.written += 1;
        }
        Ok(())
    }

    fn capture_labelled(&mut self, rig: &mut Rig, t_s: f64) -> std::io::Result<()> {
        let any: &mut dyn std::any::Any = rig.drivers.as_mut();
        let Some(world) = any.downcast_mut::<SimWorld>() else {
            return Err(std::io::Error::other(
                "--labels needs the simulator in this process (--drivers sim, no --record)",
            ));
        };
        let Ok(truth) = world.bmode_truth() else { return Ok(()) };
        let f = &truth.frame;
        if self.last_bmode == Some(f.stamp.seq) {
            return Ok(());
        }
        self.last_bmode = Some(f.stamp.seq);
        let stem = format!("bmode_{:06}_t{:08.3}", f.stamp.seq, t_s);
        write_png(&f.image, &self.dir.join(format!("{stem}.png")))?;
        let mask = Image { channels: 1, data: truth.lumen.into(), ..(*f.image).clone() };
        write_png(&mask, &self.dir.join(format!("{stem}_lumen.png")))?;
        // One row: each column's coupling, 0 (air) to 255 (coupled).
        let coupling = truth.coupling.iter().map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8).collect::<Vec<u8>>();
        let row = Image { channels: 1, height: 1, data: coupling.into(), ..(*f.image).clone() };
        write_png(&row, &self.dir.join(format!("{stem}_coupling.png")))?;
        if let Some(tumor) = truth.tumor {
            let mask = Image { channels: 1, data: tumor.into(), ..(*f.image).clone() };
            write_png(&mask, &self.dir.join(format!("{stem}_tumor.png")))?;
        }
        self.written += 1;
        Ok(())
    }
}
/// Write a frame as an 8-bit grey or RGB PNG.
pub fn write_png(image: &Image, path: &Path) -> std::io::Result<()> {
    encode_png(image, BufWriter::new(std::fs::File::create(path)?))
}

/// A frame as the bytes of an 8-bit grey or RGB PNG (the studio's rehearsal).
pub fn png_bytes(image: &Image) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::new();
    encode_png(image, &mut out)?;
    Ok(out)
}

fn encode_png(image: &Image, to: impl std::io::Write) -> std::io::Result<()> {
    let mut enc = png::Encoder::new(to, image.width, image.height);
    enc.set_color(if image.channels == 3 { png::ColorType::Rgb } else { png::ColorType::Grayscale });
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let mut w = enc.write_header().map_err(std::io::Error::other)?;
    w.write_image_data(&image.data).map_err(std::io::Error::other)?;
    w.finish().map_err(std::io::Error::other)
}
