//! The CPU twins: one plain, obviously correct Rust function per GPU kernel ("reference,
//! slow"), fed the same host-built tables, that the kernel tests compare the device against.
//!
//! Why a room of their own (vello's `cpu/`): the kernel files are about driving the device
//! (pipelines, buffers, dispatch shapes), the twins about what the result must be; kept
//! apart, a kernel can be reshaped for speed without touching the statement it is held to,
//! and the twins can be read without the device code around them. Nothing on the production
//! path calls them.

pub mod corners;
pub mod correlation;
pub mod pyramid;
pub mod warp;
