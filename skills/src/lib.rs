//! sonotree-skills
