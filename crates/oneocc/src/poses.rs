//! The frames' poses for `predict --temporal`: a `poses.txt` (the QuadOcc layout:
//! `T_world<-grid` per frame id, 3x4 row-major) or a `ground_truth/` folder (the H3O layout:
//! `T_world<-cam` in each `%06d.json`, camera frame X forward, Y right, Z up, so
//! `T_world<-grid = T_world<-cam F_y` with `F_y = diag(1, -1, 1)`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use glam::DAffine3;
use sim::dataset::{FrameTruth, read_pose_file};

/// Where the poses come from.
enum Source {
    /// A `poses.txt`, read whole (index = frame id).
    File(Vec<DAffine3>),
    /// A `ground_truth/` folder, one JSON per frame, read when asked.
    Truth,
}

/// The poses of a sequence's frames, by frame id.
pub struct FramePoses {
    path: PathBuf,
    source: Source,
}

impl FramePoses {
    /// From a `poses.txt` file or a `ground_truth/` folder.
    pub fn load(path: &Path) -> Result<Self> {
        let source = if path.is_dir() {
            Source::Truth
        } else {
            Source::File(read_pose_file(path)?)
        };
        Ok(Self {
            path: path.to_path_buf(),
            source,
        })
    }

    /// The poses beside a sequence's image folder `images`: `images/../poses.txt`, else
    /// `images/../ground_truth/`.
    pub fn beside(images: &Path) -> Result<Self> {
        let parent = images.parent().unwrap_or(Path::new("."));
        let (file, truth) = (parent.join("poses.txt"), parent.join("ground_truth"));
        if file.is_file() {
            Self::load(&file)
        } else if truth.is_dir() {
            Self::load(&truth)
        } else {
            bail!(
                "--temporal needs the frames' poses: neither {} nor {} exists; pass --poses poses.txt|ground_truth/",
                file.display(),
                truth.display()
            )
        }
    }

    /// `T_world<-grid` of frame `id` (the number of `frame`'s file name, named in errors).
    pub fn get(&self, id: u64, frame: &Path) -> Result<DAffine3> {
        match &self.source {
            Source::File(poses) => usize::try_from(id)
                .ok()
                .and_then(|i| poses.get(i).copied())
                .with_context(|| {
                    format!(
                        "{}: no pose for frame {id} in {} ({} poses)",
                        frame.display(),
                        self.path.display(),
                        poses.len()
                    )
                }),
            Source::Truth => {
                let json = self.path.join(format!("{id:06}.json"));
                let truth = FrameTruth::load(&json)
                    .with_context(|| format!("{}: its pose", frame.display()))?;
                Ok(truth.t_world_cam * sim::flip_y())
            }
        }
    }
}
