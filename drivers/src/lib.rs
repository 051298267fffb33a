//! sonotree-drivers
