//! The patient on the bed: body surfaces built from a [`Subject`](crate::subject::Subject), their breathing
//! motion, and the Rapier colliders that carry them.

pub mod body;
pub mod breathing;
pub mod landmarks;
pub mod mesh;
pub mod surface;
