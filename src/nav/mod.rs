//! Navigation core (no I/O): Earth model, attitude, strapdown mechanization from increments,
//! sensor compensation, alignment. Works on values and slices, so it is tested and
//! benchmarked alone.

pub mod align;
pub mod attitude;
pub mod compensate;
pub mod earth;
pub mod mech;

#[cfg(test)]
mod tests_laws;
