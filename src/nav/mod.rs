//! Navigation core (no I/O). So far: the Earth model used by ingest QC; the mechanization
//! follows in the navigation-core issue.

pub mod earth;
