//! The simulated probe: its frame streams, the synthesis of each frame, and
//! (for real-time runs) a render thread of its own, as a scanner has.

use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, Sender};

use nalgebra::Isometry3;
use sonotree_engine::value::Image;

use super::bmode::Synth;
use super::doppler::colour_over;
use super::imaging::{FrameState, PlaneMaps};
use super::isa::Isa;
use super::phantom::Phantom;
use super::rng::{SimRng, hash3};
use super::scenario::ProbeSpec;
use super::sensors::Stream;
use crate::{DriverError, Frame, ImageGeometry, Probe, Stamp};

/// The lumen's value in [`SimProbe::bmode_truth`].
pub const LUMEN_LABEL: u8 = 255;
/// What no segmentation can see, in [`SimProbe::bmode_truth`]: the
/// columns under a decoupled part of the face (coupling under a half) and
/// the shadow below a bone, whatever lies there.
pub const UNSEEN_LABEL: u8 = 128;

/// A B-mode frame and what it truly shows ([`SimProbe::bmode_truth`]).
#[derive(Debug, Clone)]
pub struct BmodeTruth {
    pub frame: Frame,
    /// One byte per pixel: [`LUMEN_LABEL`], [`UNSEEN_LABEL`] or 0.
    pub lumen: Vec<u8>,
    /// Per image column, left to right, the coupling of the face above it:
    /// 1 in contact through gel, 0 an air gap, graded between (the column's
    /// grey blends tissue and air by it).
    pub coupling: Vec<f32>,
    /// With a phantom that has inclusions (a tumour), one byte per pixel:
    /// [`LUMEN_LABEL`] inside one, [`UNSEEN_LABEL`] where nothing can be
    /// seen, 0 elsewhere. None without inclusions.
    pub tumor: Option<Vec<u8>>,
}

/// A frame in a stream: what it will show (the probe pose at its instant),
/// synthesised only when a consumer first reads it.
#[derive(Debug, Clone)]
pub(super) enum Slot {
    Due { t_phantom_probe: Isometry3<f64>, state: FrameState },
    Ready { image: Arc<Image>, t_phantom_probe: Isometry3<f64>, state: FrameState },
}

/// A grey image's plane and instant: the probe over the tissue and the frame state.
type GreyKey = (Kind, Isometry3<f64>, FrameState);
/// The instant plane maps show: the probe over the tissue and the frame state.
type MapsKey = (Isometry3<f64>, FrameState);

/// Which stream a frame belongs to (part of its noise seed).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Bmode = 1,
    Doppler = 2,
    /// The longitudinal plane of an X-plane pair (colour Doppler).
    XplaneLongitudinal = 3,
}

/// The simulated probe: the frame streams and the synthesis state.
///
/// Frames are lazy: the world step only records that a frame is due and where
/// the probe was; the image is synthesised when `latest_bmode` /
/// `latest_doppler` first returns it. Its noise comes from a generator seeded
/// by (scenario seed, stream, sequence number), so a frame is the same whether
/// or not the frames before it were read, and the world's own generator (the
/// sensor noise) never depends on what was read.
///
/// With [`SimProbe::render_on_thread`] (real-time runs) every frame is
/// rendered as it is acquired, on a thread of its own, and a read returns
/// the newest frame rendered: the tick never waits for a picture, and a
/// frame shows up some milliseconds after its instant, as a scanner's does.
#[derive(Debug, Clone)]
pub struct SimProbe {
    pub spec: ProbeSpec,
    pub(super) geometry: ImageGeometry,
    pub(super) bmode: Stream<Slot>,
    pub(super) doppler: Stream<Slot>,
    pub(super) next_bmode: u64,
    pub(super) next_doppler: u64,
    renderer: Renderer,
    /// NaN fault on the probe: frames are reported corrupt.
    pub(super) corrupt: bool,
    /// The longitudinal X-plane frame of the Doppler frame `seq`.
    xplane_cache: Option<(u64, Frame)>,
    ahead: RenderAhead,
}

impl SimProbe {
    pub(super) fn new(spec: ProbeSpec, phantom: Arc<Phantom>, speckle_key: u64, frame_key: u64, quiet: u32) -> Self {
        let doppler_period = if spec.doppler_rate_hz > 0.0 { 1.0 / spec.doppler_rate_hz } else { 1.0 };
        let geometry = super::imaging::geometry(&spec);
        SimProbe {
            spec,
            geometry,
            bmode: Stream::new("probe", 1.0 / spec.bmode_rate_hz, quiet),
            doppler: Stream::new("probe", doppler_period, quiet),
            next_bmode: 0,
            next_doppler: 0,
            renderer: Renderer {
                spec,
                geometry,
                phantom,
                frame_key,
                maps: PlaneMaps::default(),
                maps_key: None,
                older_maps: std::collections::VecDeque::new(),
                synth: Synth::new(speckle_key),
                buf: Vec::new(),
                greys: std::collections::VecDeque::new(),
            },
            corrupt: false,
            xplane_cache: None,
            ahead: RenderAhead(None),
        }
    }

    /// Render every frame from now on, as it is acquired, on a thread of
    /// its own (see the type's doc).
    pub fn render_on_thread(&mut self) -> std::io::Result<()> {
        if self.ahead.0.is_some() {
            return Ok(());
        }
        let mut thread = RenderThread::spawn(self.renderer.clone(), self.spec.xplane)?;
        // The frames acquired so far are the first to show.
        for (kind, stream) in [(Kind::Bmode, &self.bmode), (Kind::Doppler, &self.doppler)] {
            if let Ok((stamp, Slot::Due { t_phantom_probe, state } | Slot::Ready { t_phantom_probe, state, .. })) =
                stream.get()
            {
                thread.request(kind, stamp, t_phantom_probe, state);
            }
        }
        self.ahead.0 = Some(thread);
        Ok(())
    }

    /// Compile the pixel loops of the frames rendered from now on for `isa`
    /// (the frames are the same either way; a test compares them).
    pub fn set_isa(&mut self, isa: Isa) {
        let r = &mut self.renderer;
        r.synth.isa = isa;
        r.maps.isa = isa;
        r.older_maps.iter_mut().for_each(|(_, maps)| maps.isa = isa);
    }

    /// A B-mode frame became due at `t_s`, showing the probe at `t_phantom_probe`.
    pub(super) fn bmode_acquired(&mut self, t_s: f64, t_phantom_probe: Isometry3<f64>, state: FrameState) {
        self.acquired(Kind::Bmode, t_s, t_phantom_probe, state);
    }

    /// A colour frame became due at `t_s`.
    pub(super) fn doppler_acquired(&mut self, t_s: f64, t_phantom_probe: Isometry3<f64>, state: FrameState) {
        self.acquired(Kind::Doppler, t_s, t_phantom_probe, state);
    }

    fn acquired(&mut self, kind: Kind, t_s: f64, t_phantom_probe: Isometry3<f64>, state: FrameState) {
        let stream = if kind == Kind::Bmode { &mut self.bmode } else { &mut self.doppler };
        stream.push(t_s, Slot::Due { t_phantom_probe, state });
        let stamp = Stamp { t_s, seq: stream.last_seq() };
        if let Some(a) = &mut self.ahead.0 {
            a.request(kind, stamp, t_phantom_probe, state);
        }
    }

    fn frame(&mut self, kind: Kind) -> Result<Frame, DriverError> {
        if self.corrupt {
            return Err(DriverError::NonFinite { device: "probe", what: "frame" });
        }
        let stream = if kind == Kind::Bmode { &self.bmode } else { &self.doppler };
        let (stamp, slot) = stream.get()?;
        if let Some(a) = &mut self.ahead.0 {
            return a
                .newest(kind)
                .map(|r| r.frame)
                .ok_or(DriverError::NotAvailable { device: "probe", what: "a first rendered frame" });
        }
        let (t_phantom_probe, state) = match slot {
            Slot::Ready { image, .. } => return Ok(Frame { stamp, image }),
            Slot::Due { t_phantom_probe, state } => (t_phantom_probe, state),
        };
        let image = Arc::new(self.renderer.synthesise(kind, stamp.seq, &t_phantom_probe, &state)?);
        let stream = if kind == Kind::Bmode { &mut self.bmode } else { &mut self.doppler };
        stream.replace_latest(Slot::Ready { image: image.clone(), t_phantom_probe, state });
        Ok(Frame { stamp, image })
    }

    /// Ground truth for a segmentation's or a coupling classifier's training
    /// and scoring (never a skill's input): the newest B-mode frame, the
    /// coupling of each of its columns, and its lumen mask, one byte
    /// per pixel, [`LUMEN_LABEL`] where the pixel lies inside a vessel's
    /// lumen as the frame shows it (the tissue deformed under the probe, the
    /// lumen pulsing and squeezed), [`UNSEEN_LABEL`] where nothing can be
    /// seen (a decoupled column, a bone's shadow), 0 elsewhere. Not available while frames
    /// are rendered on a thread of their own (the plane's maps live there).
    pub fn bmode_truth(&mut self) -> Result<BmodeTruth, DriverError> {
        if self.ahead.0.is_some() {
            return Err(DriverError::NotAvailable { device: "probe", what: "labels of frames rendered on a thread" });
        }
        let frame = self.frame(Kind::Bmode)?;
        let (_, slot) = self.bmode.get()?;
        let (Slot::Ready { t_phantom_probe, state, .. } | Slot::Due { t_phantom_probe, state }) = slot;
        self.renderer.select_maps(&t_phantom_probe, &state);
        let maps = &self.renderer.maps;
        let (w, h) = (maps.width, maps.height);
        let row_m = self.spec.depth_m / h as f64;
        let unseen = |i: usize| {
            let (u, v) = (i % w, i / w);
            // The pixel's tissue depth along the beam, undeformed (as the
            // B-mode synthesis places bones and their shadows).
            let z_tissue = ((v as f64 + 0.5) * row_m) as f32 - maps.shift_m[i];
            maps.coupling[u] < 0.5 || z_tissue >= maps.col_bone_m[u]
        };
        let label = |i: usize, inside: bool| match (unseen(i), inside) {
            (true, _) => UNSEEN_LABEL,
            (false, true) => LUMEN_LABEL,
            (false, false) => 0,
        };
        let lumen = (0..w * h).map(|i| label(i, maps.vessels.sd[i] < 0.0)).collect();
        let renderer = &self.renderer;
        let tumor = (!renderer.phantom.inclusions.is_empty()).then(|| {
            let inside = maps.inclusion_mask(&renderer.phantom, &renderer.spec);
            inside.iter().enumerate().map(|(i, &inside)| label(i, inside)).collect()
        });
        Ok(BmodeTruth { frame, lumen, coupling: maps.coupling.clone(), tumor })
    }

    /// The X-plane pair for the newest Doppler frame: its cross-section and
    /// the plane rotated 90 deg about the beam at the same instant (cached
    /// per frame, with its own noise stream).
    fn xplane(&mut self) -> Result<(Frame, Frame), DriverError> {
        if !self.spec.xplane {
            return Err(DriverError::NotAvailable { device: "probe", what: "X-plane imaging" });
        }
        let cross = self.frame(Kind::Doppler)?;
        if let Some(a) = &mut self.ahead.0 {
            let long = a.newest(Kind::Doppler).and_then(|r| r.long);
            return long
                .map(|long| (cross, long))
                .ok_or(DriverError::NotAvailable { device: "probe", what: "a first rendered X-plane frame" });
        }
        if let Some((seq, long)) = &self.xplane_cache
            && *seq == cross.stamp.seq
        {
            return Ok((cross, long.clone()));
        }
        let (_, slot) = self.doppler.get()?;
        let (Slot::Ready { t_phantom_probe, state, .. } | Slot::Due { t_phantom_probe, state }) = slot;
        let long = self.renderer.longitudinal(cross.stamp, &t_phantom_probe, &state)?;
        self.xplane_cache = Some((cross.stamp.seq, long.clone()));
        Ok((cross, long))
    }
}

impl Probe for SimProbe {
    fn geometry(&self) -> ImageGeometry {
        self.geometry
    }
    fn bmode_rate_hz(&self) -> f64 {
        self.spec.bmode_rate_hz
    }
    fn doppler_rate_hz(&self) -> f64 {
        self.spec.doppler_rate_hz
    }
    fn latest_bmode(&mut self) -> Result<Frame, DriverError> {
        self.frame(Kind::Bmode)
    }
    fn latest_bmode_stamp(&mut self) -> Result<Stamp, DriverError> {
        if self.corrupt {
            return Err(DriverError::NonFinite { device: "probe", what: "frame" });
        }
        self.bmode.get().map(|(stamp, _)| stamp)
    }
    fn latest_doppler(&mut self) -> Result<Frame, DriverError> {
        if self.spec.doppler_rate_hz <= 0.0 {
            return Err(DriverError::NotAvailable { device: "probe", what: "colour Doppler" });
        }
        self.frame(Kind::Doppler)
    }
    fn latest_xplane(&mut self) -> Result<(Frame, Frame), DriverError> {
        self.xplane()
    }
}

/// The synthesis state: the plane maps of the current instant, the speckle
/// synthesiser and the greys of the last instants.
#[derive(Debug, Clone)]
struct Renderer {
    spec: ProbeSpec,
    geometry: ImageGeometry,
    phantom: Arc<Phantom>,
    /// Mixed with the stream and sequence number into each frame's noise seed.
    frame_key: u64,
    /// The plane maps of the current instant, and the instant they show.
    maps: PlaneMaps,
    maps_key: Option<MapsKey>,
    /// The maps of the instants before, oldest first: the B-mode and colour
    /// frames of one instant share them, and a colour frame shows an instant
    /// some B-mode frames old ([`Renderer::instants_kept`]), whose maps are
    /// still here.
    older_maps: std::collections::VecDeque<(MapsKey, PlaneMaps)>,
    synth: Synth,
    buf: Vec<u8>,
    /// The last greys rendered (B-mode frames, and the background of colour
    /// frames, which show a B-mode instant), newest last, by plane and instant.
    greys: std::collections::VecDeque<(GreyKey, Arc<[u8]>)>,
}

impl Renderer {
    fn synthesise(
        &mut self,
        kind: Kind,
        seq: u64,
        t_phantom_probe: &Isometry3<f64>,
        state: &FrameState,
    ) -> Result<Image, DriverError> {
        let ps = self.spec;
        self.select_maps(t_phantom_probe, state);
        // The cross-section's colour frame shows the B-mode frame of its instant.
        let plane = if kind == Kind::XplaneLongitudinal { kind } else { Kind::Bmode };
        let grey = self.grey(plane, t_phantom_probe, state);
        let (w, h) = (ps.width_px, ps.height_px);
        let spacing = self.geometry.spacing_m;
        let (channels, pixels) = match kind {
            Kind::Bmode => (1, grey),
            Kind::Doppler | Kind::XplaneLongitudinal => {
                self.maps.ensure_doppler_vessels(&self.phantom, &ps);
                let mut rng = SimRng::new(hash3(seq as i64, kind as i64, 0, self.frame_key));
                colour_over(&grey, &self.maps, &self.phantom, &ps, state, &mut rng, &mut self.buf);
                (3, Arc::from(self.buf.as_slice()))
            }
        };
        Image::new(w, h, channels, spacing, pixels)
            .ok_or(DriverError::NotAvailable { device: "probe", what: "a frame of the configured size" })
    }

    /// The X-plane's longitudinal frame of the colour frame `stamp` whose
    /// cross-section was taken at `t_phantom_probe`.
    fn longitudinal(
        &mut self,
        stamp: Stamp,
        t_phantom_probe: &Isometry3<f64>,
        state: &FrameState,
    ) -> Result<Frame, DriverError> {
        let turn = Isometry3::rotation(nalgebra::Vector3::z() * std::f64::consts::FRAC_PI_2);
        let pose = t_phantom_probe * turn;
        let image = Arc::new(self.synthesise(Kind::XplaneLongitudinal, stamp.seq, &pose, state)?);
        Ok(Frame { stamp, image })
    }

    /// How many instants of greys and maps to keep: a colour frame's B-mode
    /// instant is its latency old (80 ms at seed 002's rig: two B-mode
    /// frames), give or take a frame; a second's worth at most.
    fn instants_kept(&self) -> usize {
        let frames_old = (self.spec.doppler.latency_s.max(0.0) * self.spec.bmode_rate_hz).ceil().min(30.0);
        frames_old as usize + 2
    }

    /// Make the maps of `t_phantom_probe` and `state` the current ones:
    /// from the instants kept, or computed into the oldest one's buffers.
    fn select_maps(&mut self, t_phantom_probe: &Isometry3<f64>, state: &FrameState) {
        let key = (*t_phantom_probe, *state);
        if self.maps_key == Some(key) {
            return;
        }
        let cached = self.older_maps.iter().position(|(k, _)| *k == key).and_then(|i| self.older_maps.remove(i));
        let mut maps = match cached {
            Some((_, maps)) => maps,
            None => {
                let recycled = if self.older_maps.len() + 1 >= self.instants_kept() {
                    self.older_maps.pop_front().map(|(_, maps)| maps)
                } else {
                    None
                };
                let mut maps = recycled.unwrap_or_default();
                maps.isa = self.synth.isa;
                maps.update(&self.phantom, &self.spec, t_phantom_probe, state);
                maps
            }
        };
        std::mem::swap(&mut self.maps, &mut maps);
        if let Some(previous) = self.maps_key.replace(key) {
            self.older_maps.push_back((previous, maps));
        }
    }

    /// The grey image of `plane` at the instant `state` with the probe at
    /// `t_phantom_probe`, which `self.maps` must show: from the cache, or
    /// rendered with electronic noise keyed by the plane and the instant, so
    /// that the grey is the same whichever frame asks for it first.
    fn grey(&mut self, plane: Kind, t_phantom_probe: &Isometry3<f64>, state: &FrameState) -> Arc<[u8]> {
        let key = (plane, *t_phantom_probe, *state);
        if let Some((_, grey)) = self.greys.iter().find(|(k, _)| *k == key) {
            return grey.clone();
        }
        let mut rng = SimRng::new(hash3(state.t_s.to_bits() as i64, plane as i64, 0, self.frame_key));
        self.synth.bmode(&self.maps, &self.phantom, &self.spec, &mut rng, &mut self.buf);
        let grey: Arc<[u8]> = Arc::from(self.buf.as_slice());
        let kept = self.instants_kept();
        while self.greys.len() >= kept {
            self.greys.pop_front();
        }
        self.greys.push_back((key, grey.clone()));
        grey
    }
}

/// A frame to render: which stream, its stamp and what it shows.
struct Request {
    kind: Kind,
    stamp: Stamp,
    t_phantom_probe: Isometry3<f64>,
    state: FrameState,
}

/// A rendered frame (for a colour frame of an X-plane probe, with its
/// longitudinal plane).
#[derive(Clone)]
struct Rendered {
    kind: Kind,
    frame: Frame,
    long: Option<Frame>,
}

/// The render thread's handles and the newest frame of each stream.
struct RenderThread {
    requests: Sender<Request>,
    done: Receiver<Rendered>,
    newest_bmode: Option<Rendered>,
    newest_doppler: Option<Rendered>,
}

impl RenderThread {
    fn spawn(mut renderer: Renderer, xplane: bool) -> std::io::Result<RenderThread> {
        let (requests, jobs) = mpsc::channel::<Request>();
        let (finished, done) = mpsc::channel();
        // One core stays the control loop's: the render thread's bands run
        // on a pool of its own that leaves it free (the bytes are the same
        // on any number of threads).
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get().saturating_sub(1).max(1));
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("sim-render-{i}"))
            .build()
            .map_err(std::io::Error::other)?;
        std::thread::Builder::new().name("sim-render".into()).spawn(move || {
            pool.install(move || Self::serve(&mut renderer, xplane, &jobs, &finished));
        })?;
        Ok(RenderThread { requests, done, newest_bmode: None, newest_doppler: None })
    }

    fn serve(renderer: &mut Renderer, xplane: bool, jobs: &Receiver<Request>, finished: &Sender<Rendered>) {
        {
            while let Ok(first) = jobs.recv() {
                // Behind: only the newest frame of each stream is rendered,
                // the older ones are dropped, as a scanner under load does.
                let mut pending = vec![first];
                pending.extend(jobs.try_iter());
                let newest = |kind| pending.iter().rev().find(|r: &&Request| r.kind == kind);
                let mut batch: Vec<&Request> =
                    [newest(Kind::Bmode), newest(Kind::Doppler)].into_iter().flatten().collect();
                batch.sort_by(|a, b| a.stamp.t_s.total_cmp(&b.stamp.t_s));
                for r in batch {
                    let rendered =
                        renderer.synthesise(r.kind, r.stamp.seq, &r.t_phantom_probe, &r.state).and_then(|image| {
                            let frame = Frame { stamp: r.stamp, image: Arc::new(image) };
                            let long = if xplane && r.kind == Kind::Doppler {
                                Some(renderer.longitudinal(r.stamp, &r.t_phantom_probe, &r.state)?)
                            } else {
                                None
                            };
                            Ok(Rendered { kind: r.kind, frame, long })
                        });
                    // A frame that cannot be rendered (a bad configured size) is
                    // never shown: the stream goes stale, which the guards see.
                    if let Ok(rendered) = rendered
                        && finished.send(rendered).is_err()
                    {
                        return;
                    }
                }
            }
        }
    }

    fn request(&mut self, kind: Kind, stamp: Stamp, t_phantom_probe: Isometry3<f64>, state: FrameState) {
        // A render thread that ended shows no new frames: the stream goes stale.
        let _ = self.requests.send(Request { kind, stamp, t_phantom_probe, state });
    }

    /// The newest rendered frame of `kind`'s stream.
    fn newest(&mut self, kind: Kind) -> Option<Rendered> {
        for r in self.done.try_iter() {
            match r.kind {
                Kind::Bmode => self.newest_bmode = Some(r),
                _ => self.newest_doppler = Some(r),
            }
        }
        if kind == Kind::Bmode { self.newest_bmode.clone() } else { self.newest_doppler.clone() }
    }
}

/// The render thread, if any. A copy of the probe renders inline (the
/// thread and its channels belong to the original).
struct RenderAhead(Option<RenderThread>);

impl Clone for RenderAhead {
    fn clone(&self) -> Self {
        RenderAhead(None)
    }
}

impl std::fmt::Debug for RenderAhead {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() { "RenderAhead(thread)" } else { "RenderAhead(inline)" })
    }
}
