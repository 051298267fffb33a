//! `--frames DIR`: every new B-mode and Doppler frame the probe delivered,
//! as PNG, so a person can look at what the skills saw.

use std::io::BufWriter;
use std::path::{Path, PathBuf};

use sonotree_engine::value::Image;
use sonotree_skills::Rig;

pub struct FrameDump {
    dir: PathBuf,
    last_bmode: Option<u64>,
    last_doppler: Option<u64>,
    pub written: usize,
}

impl FrameDump {
    pub fn new(dir: &Path) -> std::io::Result<FrameDump> {
        std::fs::create_dir_all(dir)?;
        Ok(FrameDump { dir: dir.to_path_buf(), last_bmode: None, last_doppler: None, written: 0 })
    }

    /// Write the frames that are new since the last call. Missing or silent
    /// streams are skipped: the guards, not the dump, deal with them.
    pub fn capture(&mut self, rig: &mut Rig, t_s: f64) -> std::io::Result<()> {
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
