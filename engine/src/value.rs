//! Typed blackboard values. Large data (images, volumes, point sets) travel by
//! shared handle (`Arc`), so writing a frame to the blackboard copies no pixels.

use std::fmt;
use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Vector3};

use crate::units::{Dim, Quantity};

/// An image as a device delivers it: row-major, 8 bits per channel, with the
/// physical size of a pixel so that pixel distances convert to millimetres.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// 1 for B-mode grey, 3 for RGB (Doppler colour).
    pub channels: u8,
    /// Pixel size (x across the array, y in depth), in metres.
    pub spacing_m: [f64; 2],
    pub data: Arc<[u8]>,
}

impl Image {
    /// An image, or `None` when the buffer does not match the dimensions.
    pub fn new(width: u32, height: u32, channels: u8, spacing_m: [f64; 2], data: Arc<[u8]>) -> Option<Image> {
        let expected = (width as usize).checked_mul(height as usize)?.checked_mul(channels as usize)?;
        (expected == data.len() && matches!(channels, 1 | 3)).then_some(Image {
            width,
            height,
            channels,
            spacing_m,
            data,
        })
    }

    /// The pixel (x, y), channel c; `None` outside the image.
    pub fn get(&self, x: u32, y: u32, c: u8) -> Option<u8> {
        if x >= self.width || y >= self.height || c >= self.channels {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * self.channels as usize + c as usize;
        self.data.get(i).copied()
    }
}

/// A voxel volume (e.g. a reconstructed vessel mask), `f32` per voxel.
#[derive(Debug, Clone, PartialEq)]
pub struct Volume {
    pub dims: [usize; 3],
    pub spacing_m: [f64; 3],
    /// Pose of the voxel grid's origin corner in the robot base frame.
    pub t_base_volume: Isometry3<f64>,
    pub data: Arc<[f32]>,
}

/// An image and where it was taken: the pose of its image frame (origin at
/// the top-left pixel corner, x along columns, y along rows) in the robot base
/// frame. A sweep is a sequence of them (seed 000 eq. 1: one image per
/// reached pose).
#[derive(Debug, Clone, PartialEq)]
pub struct PosedImage {
    pub t_base_image: Isometry3<f64>,
    pub image: Arc<Image>,
}

/// A type a blackboard entry can have; what skills declare they read and write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ValueType {
    Quantity(Dim),
    Bool,
    Text,
    Vector3,
    /// A point in an image, in pixels (column, row).
    ImagePoint,
    Pose,
    Points,
    Image,
    Volume,
    PosedImages,
}

impl fmt::Display for ValueType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ValueType::Quantity(d) => write!(f, "{d}"),
            ValueType::Bool => f.write_str("yes/no flag"),
            ValueType::Text => f.write_str("text"),
            ValueType::Vector3 => f.write_str("3D vector"),
            ValueType::ImagePoint => f.write_str("image point"),
            ValueType::Pose => f.write_str("pose"),
            ValueType::Points => f.write_str("point set"),
            ValueType::Image => f.write_str("image"),
            ValueType::Volume => f.write_str("volume"),
            ValueType::PosedImages => f.write_str("images with their poses"),
        }
    }
}

/// A blackboard value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Quantity(Quantity),
    Bool(bool),
    Text(Arc<str>),
    Vector3(Vector3<f64>),
    /// Column and row in pixels (fractional).
    ImagePoint([f64; 2]),
    Pose(Isometry3<f64>),
    Points(Arc<[Point3<f64>]>),
    Image(Arc<Image>),
    Volume(Arc<Volume>),
    PosedImages(Arc<[PosedImage]>),
}

impl Value {
    pub fn value_type(&self) -> ValueType {
        match self {
            Value::Quantity(q) => ValueType::Quantity(q.dim),
            Value::Bool(_) => ValueType::Bool,
            Value::Text(_) => ValueType::Text,
            Value::Vector3(_) => ValueType::Vector3,
            Value::ImagePoint(_) => ValueType::ImagePoint,
            Value::Pose(_) => ValueType::Pose,
            Value::Points(_) => ValueType::Points,
            Value::Image(_) => ValueType::Image,
            Value::Volume(_) => ValueType::Volume,
            Value::PosedImages(_) => ValueType::PosedImages,
        }
    }

    pub fn as_quantity(&self) -> Option<Quantity> {
        match self {
            Value::Quantity(q) => Some(*q),
            _ => None,
        }
    }
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Quantity(q) => write!(f, "{q}"),
            Value::Bool(b) => write!(f, "{b}"),
            Value::Text(t) => write!(f, "{t}"),
            Value::Vector3(v) => write!(f, "[{:.4}, {:.4}, {:.4}]", v.x, v.y, v.z),
            Value::ImagePoint([u, v]) => write!(f, "({u:.1} px, {v:.1} px)"),
            Value::Pose(p) => {
                let t = p.translation.vector;
                write!(f, "pose at [{:.4}, {:.4}, {:.4}] m", t.x, t.y, t.z)
            }
            Value::Points(p) => write!(f, "{} points", p.len()),
            Value::Image(i) => write!(f, "{}x{} image", i.width, i.height),
            Value::Volume(v) => write!(f, "{}x{}x{} volume", v.dims[0], v.dims[1], v.dims[2]),
            Value::PosedImages(p) => write!(f, "{} posed images", p.len()),
        }
    }
}
