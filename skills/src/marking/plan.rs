//! The margin plan of seed 004 as skills:
//!
//! - `capture_surface`: one point cloud of the organ from the stereo camera
//!   (§III.D), brought from the landmark frame its markers are on into the
//!   probe arm's base by the arm's registration to that frame;
//! - `plan_margin`: the tumour's convex hull with outward normals, the hull
//!   grown by the margin d_m (eq. 11-14), projected onto the surface cloud
//!   by DPP or CPP (§III.G, eq. 23-25), and the outer edge of the projected
//!   points in the tangent plane at the surface point closest to the
//!   tumour: the trajectory, resampled along its length for a marking tool.
//!
//! Before it publishes a plan, `plan_margin` checks what it can check
//! without the truth: enough boundary points, a hull at least as large as
//! the smallest tumour the scan accepts in every direction, and a
//! trajectory that encloses the tumour's own projection with the margin.

use nalgebra::{Point3, Unit, Vector3};
use sonotree_drivers::DriverError;
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::Registry;
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Context, Declared, Skill, Status};

use super::margin::{self, Projection};
use super::scan::TUMOR_POINTS;
use super::surface::SurfaceCloud;
use super::tool::T_BASE_REF;
use crate::Rig;

pub const SURFACE_POINTS: &str = "surface_points";
pub const SURFACE_VIEW: &str = "surface_view";
pub const TUMOR_HULL: &str = "tumor_hull";
pub const TUMOR_CENTROID: &str = "tumor_centroid";
pub const MARGIN_POINTS: &str = "margin_points";
pub const MARGIN_TRAJECTORY: &str = "margin_trajectory";
pub const MARGIN_AREA: &str = "margin_area";
pub const MARGIN_METHOD: &str = "margin_method";
pub const MARGIN_DISTANCE: &str = "margin_distance";

/// Fewest boundary points for a hull worth planning on.
const MIN_TUMOR_POINTS: usize = 50;
pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<CaptureSurface>()?;
    r.add::<PlanMargin>()
}

/// The camera's cloud on the blackboard (`capture_surface`'s entries) with
/// its PCA normals within `normal_radius_m`: what `plan_margin` projects onto
/// and `mark` orients the tool by.
pub(crate) fn surface_cloud(
    cx: &Context<Rig>,
    points: Slot,
    view: Slot,
    normal_radius_m: f64,
) -> Result<SurfaceCloud, String> {
    let (Some(Value::Points(cloud)), Some(Value::Vector3(view))) = (cx.bb.get(points), cx.bb.get(view)) else {
        return Err("no surface point cloud (capture_surface first)".into());
    };
    SurfaceCloud::new(cloud.to_vec(), Unit::new_normalize(*view), normal_radius_m)
        .map_err(|e| format!("surface cloud: {e}"))
}

/// Take one point cloud of the organ's surface with the stereo camera (seed 004)
#[derive(Declared)]
#[skill(name = "capture_surface", needs = "camera")]
struct CaptureSurface {
    /// The landmark frame in the probe arm's base frame, from coregister_arms or register_probe_arm
    #[read(name = T_BASE_REF, ty = ValueType::Pose)]
    reference: Slot,
    /// Surface points, base frame
    #[write(name = SURFACE_POINTS, ty = ValueType::Points)]
    points: Slot,
    /// From the surface towards the camera, base frame
    #[write(name = SURFACE_VIEW, ty = ValueType::Vector3)]
    view: Slot,
}

impl Skill<Rig> for CaptureSurface {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(&Value::Pose(t_base_ref)) = cx.bb.get(self.reference) else {
            cx.log("capture_surface: the camera's cloud is in the landmark frame, and the probe arm is not registered to it (coregister_arms or register_probe_arm first)");
            return Status::Failure;
        };
        let Some(camera) = cx.world.drivers.camera() else {
            cx.log("capture_surface: the rig has no camera");
            return Status::Failure;
        };
        match camera.capture() {
            Ok(scan) => {
                let n = scan.points_ref.len();
                cx.log(format!("capture_surface: {n} surface points"));
                let points: Vec<Point3<f64>> = scan.points_ref.iter().map(|p| t_base_ref * p).collect();
                // Declared types: no refusal.
                let _ = cx.bb.set(self.points, Value::Points(points.into()));
                let _ = cx.bb.set(self.view, Value::Vector3(t_base_ref.rotation * scan.view_ref.into_inner()));
                Status::Success
            }
            Err(e @ (DriverError::Silent { .. } | DriverError::NotAvailable { .. })) => {
                cx.log(format!("capture_surface: no point cloud: {e}"));
                Status::Failure
            }
            Err(e) => {
                cx.log(format!("capture_surface: {e}"));
                Status::Failure
            }
        }
    }
}

/// Grow the tumour's convex hull by the margin, project it onto the surface (DPP or CPP) and take its outer edge as the marking trajectory (seed 004 eq. 11-14)
#[derive(Declared)]
#[skill(name = "plan_margin")]
struct PlanMargin {
    /// Resection margin d_m (seed 004: 7.5 mm)
    #[param(unit = LENGTH, default = "7.5 mm", range("0 mm", "30 mm"))]
    margin: f64,
    /// cpp: each point to its closest surface point; dpp: all along the tumour centroid's closest-point direction
    #[param(choice("cpp", "dpp"), default = "cpp")]
    projection: String,
    /// Surface normals by PCA within this radius (seed 004: 10 mm)
    #[param(unit = LENGTH, default = "10 mm", range("3 mm", "30 mm"))]
    normal_radius: f64,
    /// Spacing of the trajectory's points along its length
    #[param(unit = LENGTH, default = "1 mm", range("0.1 mm", "10 mm"))]
    step: f64,
    /// Refuse a hull narrower than this in any direction
    #[param(unit = LENGTH, default = "3 mm", range("0.5 mm", "50 mm"))]
    min_size: f64,
    /// From segment_tumor
    #[read(name = TUMOR_POINTS, ty = ValueType::Points)]
    tumor: Slot,
    /// From capture_surface
    #[read(name = SURFACE_POINTS, ty = ValueType::Points)]
    surface: Slot,
    /// From capture_surface
    #[read(name = SURFACE_VIEW, ty = ValueType::Vector3)]
    view: Slot,
    /// Vertices of the tumour's convex hull, base frame
    #[write(name = TUMOR_HULL, ty = ValueType::Points)]
    hull: Slot,
    /// Centroid of the hull, base frame, m
    #[write(name = TUMOR_CENTROID, ty = ValueType::Vector3)]
    centroid: Slot,
    /// The hull's vertices grown by the margin (eq. 14)
    #[write(name = MARGIN_POINTS, ty = ValueType::Points)]
    grown: Slot,
    /// The marking trajectory on the surface, a closed loop, base frame
    #[write(name = MARGIN_TRAJECTORY, ty = ValueType::Points)]
    trajectory: Slot,
    /// Area inside the trajectory in its tangent plane, mm^2
    #[write(name = MARGIN_AREA, ty = ValueType::Quantity(Dim::NONE))]
    area: Slot,
    /// The projection the plan used: cpp or dpp
    #[write(name = MARGIN_METHOD, ty = ValueType::Text)]
    method: Slot,
    /// The margin the plan used
    #[write(name = MARGIN_DISTANCE, ty = ValueType::Quantity(Dim::LENGTH))]
    distance: Slot,
}

impl PlanMargin {
    fn plan(&self, cx: &Context<Rig>) -> Result<Plan, String> {
        let Some(Value::Points(tumor)) = cx.bb.get(self.tumor) else {
            return Err("no tumour points (did segment_tumor see the tumour?)".into());
        };
        if tumor.len() < MIN_TUMOR_POINTS {
            return Err(format!("only {} tumour boundary points; at least {MIN_TUMOR_POINTS} are needed", tumor.len()));
        }
        // The manifest's choices parse (cpp, dpp).
        let projection: Projection = self.projection.parse().map_err(|e: margin::MarginError| e.to_string())?;
        let cloud = surface_cloud(cx, self.surface, self.view, self.normal_radius)?;
        let hull = margin::convex_hull_with_normals(tumor).map_err(|e| e.to_string())?;
        let width = narrowest_width(&hull.vertices);
        if width < self.min_size {
            return Err(format!(
                "the tumour's hull is only {:.1} mm across in its narrowest direction (min_size {:.1} mm): the scan did not cover it",
                width * 1e3,
                self.min_size * 1e3
            ));
        }
        let grown = margin::offset(&hull, self.margin);
        let projected = margin::project(&grown, &cloud, projection, &hull.centroid).map_err(|e| e.to_string())?;
        let outline = margin::planar_hull_trajectory(&projected, &cloud, &hull.centroid).map_err(|e| e.to_string())?;
        let plane = margin::plane_coordinates(&outline.ccp, &outline.ccp_normal);
        let loop_2d: Vec<[f64; 2]> = outline.points.iter().map(|p| plane.to_plane(p)).collect();
        // The tumour's own projection into the same plane must lie inside
        // the outline with room for the margin (less the projection's
        // stretch on a curved surface, which only enlarges the outline).
        let tumor_2d = margin::plane_convex_hull(&hull.vertices.iter().map(|p| plane.to_plane(p)).collect::<Vec<_>>());
        let (_, area_tumor, inside) = margin::plane_polygon_area_overlap(&loop_2d, &tumor_2d);
        if inside < 0.99 * area_tumor {
            return Err(format!(
                "the trajectory leaves {:.0} % of the tumour's outline outside it",
                100.0 * (1.0 - inside / area_tumor.max(1e-12))
            ));
        }
        // A margin past the organ's edge cannot be marked: the tool finds
        // no tissue there.
        let spacing = cloud.spacing();
        let nearest_camera_point =
            |p: &Point3<f64>| cloud.points().iter().map(|q| (p - q).norm()).fold(f64::INFINITY, f64::min);
        let off: Vec<(&Point3<f64>, f64)> = outline
            .points
            .iter()
            .filter(|p| cloud.lies_past_edge(p, spacing))
            .map(|p| (p, nearest_camera_point(p)))
            .collect();
        if let Some((p, distance)) = off.iter().copied().max_by(|a, b| a.1.total_cmp(&b.1)) {
            return Err(format!(
                "the margin runs off the organ: {} of its {} points lie past the edge of the surface the camera saw, \
                 the farthest at ({:.1}, {:.1}, {:.1}) mm in the probe arm's base frame, {:.1} mm from the nearest \
                 camera point; there is no tissue to mark there (a smaller `margin`, or a camera view that covers it)",
                off.len(),
                outline.points.len(),
                p.x * 1e3,
                p.y * 1e3,
                p.z * 1e3,
                distance * 1e3
            ));
        }
        let area = margin::plane_polygon_area(&loop_2d);
        Ok(Plan {
            trajectory: margin::resample_loop(&outline.points, self.step),
            hull: hull.vertices.clone(),
            centroid: hull.centroid,
            grown,
            area_m2: area,
        })
    }
}

struct Plan {
    hull: Vec<Point3<f64>>,
    centroid: Point3<f64>,
    grown: Vec<Point3<f64>>,
    trajectory: Vec<Point3<f64>>,
    area_m2: f64,
}

/// The hull's smallest extent over a fan of directions (its width), m.
fn narrowest_width(points: &[Point3<f64>]) -> f64 {
    let mut best = f64::INFINITY;
    // Directions on a coarse sphere: enough to tell a flat hull from a round one.
    for i in 0..12 {
        for j in 0..12 {
            let (theta, phi) = (std::f64::consts::PI * (i as f64 + 0.5) / 12.0, std::f64::consts::PI * j as f64 / 12.0);
            let d = Vector3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos());
            let (lo, hi) = points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                let s = p.coords.dot(&d);
                (lo.min(s), hi.max(s))
            });
            best = best.min(hi - lo);
        }
    }
    best
}

impl Skill<Rig> for PlanMargin {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match self.plan(cx) {
            Ok(plan) => {
                cx.log(format!(
                    "plan_margin: hull of {} vertices; {} trajectory points, {:.0} mm^2 inside",
                    plan.hull.len(),
                    plan.trajectory.len(),
                    plan.area_m2 * 1e6
                ));
                // Declared types: no refusal.
                let _ = cx.bb.set(self.hull, Value::Points(plan.hull.into()));
                let _ = cx.bb.set(self.centroid, Value::Vector3(plan.centroid.coords));
                let _ = cx.bb.set(self.grown, Value::Points(plan.grown.into()));
                let _ = cx.bb.set(self.trajectory, Value::Points(plan.trajectory.into()));
                let _ = cx.bb.set(self.area, Value::Quantity(Quantity::new(plan.area_m2 * 1e6, Dim::NONE)));
                let _ = cx.bb.set(self.method, Value::Text(self.projection.as_str().into()));
                let _ = cx.bb.set(self.distance, Value::Quantity(Quantity::new(self.margin, Dim::LENGTH)));
                Status::Success
            }
            Err(e) => {
                cx.log(format!("plan_margin: {e}"));
                Status::Failure
            }
        }
    }
}
