//! The layout of a dataset directory: which file holds which table. Every stage asks here
//! instead of spelling file names (the names follow `log::Stream::table_name`).

use std::path::{Path, PathBuf};

use super::manifest::{IngestManifest, ManifestError, MANIFEST_FILE};
use crate::log::{Stream, System};

/// The sensor tables of both systems, in the order IMU A, IMU B, turntable A, turntable B.
pub const SENSOR_FILES: [&str; 4] = ["imu_a.parquet", "imu_b.parquet", "turntable_a.parquet", "turntable_b.parquet"];
/// The QC events and rejected records tables.
pub const QC_EVENTS_FILE: &str = "qc_events.parquet";
pub const REJECTED_FILE: &str = "rejected.parquet";

/// Every file a dataset directory may hold (what `overwrite` may replace).
pub const DATASET_FILES: [&str; 11] = [
    MANIFEST_FILE,
    SENSOR_FILES[0],
    SENSOR_FILES[1],
    SENSOR_FILES[2],
    SENSOR_FILES[3],
    "reference.parquet",
    "truth.parquet",
    QC_EVENTS_FILE,
    REJECTED_FILE,
    SPOOL_FILES[0],
    SPOOL_FILES[1],
];
/// The IMU spools of the direct path ([`crate::dataset::spool`]), transient.
pub const SPOOL_FILES: [&str; 2] = ["imu_a.spool", "imu_b.spool"];

/// A dataset directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Dataset {
    dir: PathBuf,
}

impl Dataset {
    pub fn at(dir: &Path) -> Self {
        Self { dir: dir.to_path_buf() }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The table file of a stream (`imu_a.parquet`, `reference.parquet`, …).
    pub fn table(&self, s: Stream) -> PathBuf {
        self.dir.join(format!("{}.parquet", s.table_name()))
    }

    pub fn imu(&self, s: System) -> PathBuf {
        self.table(Stream::Imu(s))
    }

    pub fn turntable(&self, s: System) -> PathBuf {
        self.table(Stream::Turntable(s))
    }

    pub fn reference(&self) -> PathBuf {
        self.table(Stream::Reference)
    }

    pub fn truth(&self) -> PathBuf {
        self.table(Stream::Truth)
    }

    pub fn qc_events(&self) -> PathBuf {
        self.dir.join(QC_EVENTS_FILE)
    }

    pub fn rejected(&self) -> PathBuf {
        self.dir.join(REJECTED_FILE)
    }

    pub fn manifest_path(&self) -> PathBuf {
        self.dir.join(MANIFEST_FILE)
    }

    /// The manifest, read strictly (`IngestManifest::read`).
    pub fn manifest(&self) -> Result<IngestManifest, ManifestError> {
        IngestManifest::read(&self.dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_layout_names_the_files_the_constants_list() {
        let d = Dataset::at(Path::new("/d"));
        let sensors = [d.imu(System::A), d.imu(System::B), d.turntable(System::A), d.turntable(System::B)];
        for (p, f) in sensors.iter().zip(SENSOR_FILES) {
            assert_eq!(p, &Path::new("/d").join(f));
        }
        for p in [d.reference(), d.truth(), d.qc_events(), d.rejected(), d.manifest_path()] {
            let name = p.file_name().unwrap().to_str().unwrap();
            assert!(DATASET_FILES.contains(&name), "{name}");
        }
    }
}
