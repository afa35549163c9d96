//! `talo ingest`: recordings of datasets and other tools converted into a scene folder
//! (DESIGN.md §3.1). One adapter per source, each a module whose entry function reads its input
//! and writes through a [`SceneOutput`]: [`waymo`] (v2 parquet components and v1 TFRecords of
//! `Frame` protos), [`nuscenes`] (the JSON tables and their sample files), [`video`] (a folder of
//! frames or a video file, decoded by the `ffmpeg` program) and [`mcap`] (Foxglove and ROS 2
//! recordings). An adapter converts the dataset's own conventions (camera axes, quaternion order,
//! time units, sensor frames) once, here; the scene folder only holds talo's. A scene is written
//! into a temporary sibling folder and renamed into place only after it validates, so a failed
//! ingest leaves nothing behind. Depends on `scene` and `geom` only.

pub mod mcap;
pub mod nuscenes;
pub mod video;
pub mod waymo;

mod output;
mod sampling;

pub use output::SceneOutput;
pub use sampling::Rate;
