//! Probe-tissue contact: the face sampled on a grid, each sample's penetration
//! below the surface (parry point projection), and a spring-damper along the
//! surface normal, F = k * pen * (1 + pen / pen_s) + c * d/dt pen with pen the
//! mean positive penetration: tissue stiffens as it is indented (the
//! stiffness doubles at `stiffening_m`). Friction in the contact plane is
//! [`Friction`]. How the indentation moves what the image shows is
//! [`super::tissue`].

use nalgebra::{Isometry3, Point3, Vector3};

use super::phantom::Phantom;
use super::scenario::{ContactSpec, ProbeSpec};

/// Face samples across the array and along the elevation.
const SAMPLES_X: usize = 16;
const SAMPLES_Y: usize = 3;

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactState {
    /// Mean positive penetration over the face samples, m.
    pub penetration_m: f64,
    /// Force of the tissue on the probe, phantom frame, N.
    pub force_phantom: Vector3<f64>,
    /// Torque of that force about the probe origin, phantom frame, N m.
    pub torque_phantom: Vector3<f64>,
    /// |force| along the surface normal, N.
    pub normal_force_n: f64,
    /// The surface normal the force acts along, and the point it acts at
    /// relative to the probe origin, phantom frame.
    pub normal_phantom: Vector3<f64>,
    pub lever_phantom: Vector3<f64>,
    /// How fast the force grows as the face moves in along the normal over
    /// the next step, N/m: the spring's slope and the rate term's c / dt
    /// (what a compliant arm's give has to be solved against: [`super::arm`]).
    pub stiffness_n_per_m: f64,
}

/// Contact from the probe pose; `prev_pen` and `dt` give the damping rate.
pub fn contact(
    phantom: &Phantom,
    t_phantom_probe: &Isometry3<f64>,
    probe: &ProbeSpec,
    spec: &ContactSpec,
    prev_pen: f64,
    dt: f64,
) -> ContactState {
    let mut sum_pen = 0.0;
    let mut normal = Vector3::zeros();
    let mut centroid = Vector3::zeros();
    for iy in 0..SAMPLES_Y {
        let y = (iy as f64 / (SAMPLES_Y - 1) as f64 - 0.5) * probe.face_thickness_m;
        for ix in 0..SAMPLES_X {
            let x = ((ix as f64 + 0.5) / SAMPLES_X as f64 - 0.5) * probe.width_m;
            let p_probe = Point3::new(x, y, 0.0);
            let p = t_phantom_probe * p_probe;
            if let Some((pen, n)) = phantom.penetration(&p)
                && pen > 0.0
            {
                sum_pen += pen;
                normal += n * pen;
                centroid += p.coords * pen;
            }
        }
    }
    let n_samples = (SAMPLES_X * SAMPLES_Y) as f64;
    let pen = sum_pen / n_samples;
    if pen <= 0.0 {
        return ContactState::default();
    }
    let n = normal.try_normalize(1e-12).unwrap_or_else(Vector3::z);
    let rate = if dt > 0.0 { (pen - prev_pen) / dt } else { 0.0 };
    let stiffening = if spec.stiffening_m > 0.0 { 1.0 + pen / spec.stiffening_m } else { 1.0 };
    let magnitude = (spec.stiffness_n_per_m * pen * stiffening + spec.damping_n_s_per_m * rate).max(0.0);
    // d magnitude / d pen for the next step: k (1 + 2 pen / pen_s) + c / dt,
    // taken for the whole face: where only part of it touches, the mean
    // penetration grows by that share of a move, so this is an upper bound
    // (the give then settles a little slower there, and stays stable).
    let slope = if spec.stiffening_m > 0.0 { 1.0 + 2.0 * pen / spec.stiffening_m } else { 1.0 };
    let rate_stiffness = if dt > 0.0 { spec.damping_n_s_per_m / dt } else { 0.0 };
    let force = n * magnitude;
    let at = centroid / sum_pen;
    let r = at - t_phantom_probe.translation.vector;
    ContactState {
        penetration_m: pen,
        force_phantom: force,
        torque_phantom: r.cross(&force),
        normal_force_n: magnitude,
        normal_phantom: n,
        lever_phantom: r,
        stiffness_n_per_m: if magnitude > 0.0 { spec.stiffness_n_per_m * slope + rate_stiffness } else { 0.0 },
    }
}

/// The tangential stiffness of an elastic half-space's contact against its
/// normal one, 2 (1 - nu) / (2 - nu) (Mindlin 1949), for incompressible
/// tissue (nu = 0.5).
const TANGENTIAL_STIFFNESS_RATIO: f64 = 2.0 / 3.0;

/// Coulomb friction of the face on the tissue, which seed 003 (section 2.2)
/// names among the loads that bend a PSM's wrist: "friction forces within
/// the contact plane". Elasto-plastic (Dahl's model in its rate-free
/// limit): the face's contact point sticks to the surface through a
/// tangential spring (the tissue's shear) until the spring's pull reaches
/// mu times the normal force, and slides beyond it. So the face holds on
/// where the probe stops, and the pull reverses when the probe does.
#[derive(Debug, Clone, Copy, Default)]
pub struct Friction {
    /// The spring's stretch in the contact plane, phantom frame, m.
    stretch_phantom: Vector3<f64>,
    /// The probe over the tissue at the previous step.
    previous: Option<Isometry3<f64>>,
}

impl Friction {
    /// Add the friction at the contact's point to `state` (force and
    /// torque), from how that point of the face moved since the last step;
    /// returns it (phantom frame, N).
    pub fn apply(
        &mut self,
        state: &mut ContactState,
        t_phantom_probe: &Isometry3<f64>,
        spec: &ContactSpec,
    ) -> Vector3<f64> {
        let previous = self.previous.replace(*t_phantom_probe);
        if spec.friction <= 0.0 || state.normal_force_n <= 0.0 {
            self.stretch_phantom = Vector3::zeros();
            return Vector3::zeros();
        }
        let n = state.normal_phantom;
        // The face's point now at the contact, and where it was a step ago:
        // a face rolling over the surface does not slide.
        let at = Point3::from(t_phantom_probe.translation.vector + state.lever_phantom);
        let on_face = t_phantom_probe.inverse() * at;
        let slide = previous.map_or_else(Vector3::zeros, |p| at - p * on_face);
        let mut stretch = self.stretch_phantom + slide;
        stretch -= n * n.dot(&stretch);
        let k_t = TANGENTIAL_STIFFNESS_RATIO * spec.stiffness_n_per_m;
        let limit = spec.friction * state.normal_force_n / k_t;
        let length = stretch.norm();
        if length > limit {
            stretch *= limit / length;
        }
        self.stretch_phantom = stretch;
        let f = -k_t * stretch;
        state.force_phantom += f;
        state.torque_phantom += state.lever_phantom.cross(&f);
        f
    }
}

/// Per image column: is the face coupled (within the gel gap of the surface)?
pub fn coupled_columns(
    phantom: &Phantom,
    t_phantom_probe: &Isometry3<f64>,
    probe: &ProbeSpec,
    gap_m: f64,
    out: &mut Vec<bool>,
) {
    out.clear();
    let w = probe.width_px as usize;
    let sx = probe.width_m / w.max(1) as f64;
    for u in 0..w {
        let p = t_phantom_probe * Point3::new((u as f64 + 0.5) * sx - probe.width_m / 2.0, 0.0, 0.0);
        out.push(phantom.penetration(&p).is_some_and(|(pen, _)| pen > -gap_m));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    /// A face pressed with 2 N on a horizontal surface, touching 30 mm below
    /// the probe origin, moved to `x` along the surface.
    fn pressed(friction: &mut Friction, x: f64, spec: &ContactSpec) -> Vector3<f64> {
        let mut state = ContactState {
            normal_force_n: 2.0,
            force_phantom: Vector3::new(0.0, 0.0, 2.0),
            normal_phantom: Vector3::z(),
            lever_phantom: Vector3::new(0.0, 0.0, -0.03),
            ..ContactState::default()
        };
        let f = friction.apply(&mut state, &Isometry3::translation(x, 0.0, 0.03), spec);
        assert_eq!(state.force_phantom - Vector3::new(0.0, 0.0, 2.0), f, "added to the contact's force");
        f
    }

    #[test]
    fn the_face_sticks_up_to_mu_n_slides_beyond_and_the_pull_reverses_with_the_motion() {
        let spec = ContactSpec { friction: 0.3, ..ContactSpec::default() };
        let k_t = TANGENTIAL_STIFFNESS_RATIO * spec.stiffness_n_per_m;
        let slip_m = 0.3 * 2.0 / k_t;
        let mut f = Friction::default();
        assert_eq!(pressed(&mut f, 0.0, &spec), Vector3::zeros());
        // Stuck: the tissue's shear spring pulls back.
        let stuck = pressed(&mut f, 0.5 * slip_m, &spec);
        assert!((stuck.x + 0.3).abs() < 1e-9 && stuck.y.abs() < 1e-12, "{stuck}");
        // Sliding on: mu N against the motion, however far.
        for x in [2.0 * slip_m, 0.01, 0.02] {
            assert!((pressed(&mut f, x, &spec).x + 0.6).abs() < 1e-9);
        }
        // Back by less than the spring's travel: still pulling back, less.
        let eased = pressed(&mut f, 0.02 - slip_m, &spec);
        assert!(eased.x.abs() < 1e-9, "{eased}");
        // Back by twice it: sliding the other way.
        assert!((pressed(&mut f, 0.02 - 3.0 * slip_m, &spec).x - 0.6).abs() < 1e-9);
        // No friction coefficient, no friction.
        let mut none = Friction::default();
        pressed(&mut none, 0.0, &ContactSpec::default());
        assert_eq!(pressed(&mut none, 0.01, &ContactSpec::default()), Vector3::zeros());
    }

    #[test]
    fn a_face_rocking_about_its_contact_does_not_slide_and_lifting_it_off_lets_go() {
        let spec = ContactSpec { friction: 0.3, ..ContactSpec::default() };
        let mut f = Friction::default();
        pressed(&mut f, 0.0, &spec);
        // Turned 5 deg about the contact point (30 mm below the origin).
        let at = Vector3::new(0.0, 0.0, 0.0);
        let turn = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 5f64.to_radians());
        let origin = at + turn * Vector3::new(0.0, 0.0, 0.03);
        let mut state = ContactState {
            normal_force_n: 2.0,
            normal_phantom: Vector3::z(),
            lever_phantom: at - origin,
            ..ContactState::default()
        };
        let rocked = f.apply(&mut state, &Isometry3::from_parts(origin.into(), turn), &spec);
        assert!(rocked.norm() < 1e-9, "{rocked}");
        // Out of contact the spring lets go: back in contact elsewhere, no pull.
        f.apply(&mut ContactState::default(), &Isometry3::translation(0.05, 0.0, 0.04), &spec);
        assert_eq!(pressed(&mut f, 0.05, &spec), Vector3::zeros());
    }
}
