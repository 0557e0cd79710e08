//! Mapping: optimising a Gaussian map on posed images (METHOD.md §1.3–1.4). The pieces live in submodules;
//! the losses are in [`crate::loss`] and the optimiser in [`crate::optim`].
//!
//! - [`pseudo_views`]: the shortest-path ordering of the mapping poses and the interpolated pseudo views of
//!   few-shot training.

pub mod pseudo_views;
