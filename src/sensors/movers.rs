//! Moving boxes (other vehicles' hulls) that a batch of sensor poses meets, pose by pose: a
//! batch of many teams senses in one call, each vehicle meeting its own teammates' hulls.

use crate::error::{Error, Result};
use crate::math::{Quat, Vec3};

/// An oriented box: centre (m), rotation (box to scene), half sizes (m).
pub type Hull = (Vec3, Quat, [f32; 3]);

/// For each pose of a batch, the moving boxes it meets: pose i meets
/// [`PoseMovers::of_pose`]`(i)`. Build it pose by pose with [`PoseMovers::push_pose`], in the
/// batch's order; [`PoseMovers::clear`] keeps the allocation for the next batch.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PoseMovers {
    boxes: Vec<Hull>,
    /// Pose i meets `boxes[ranges[i].0 .. ranges[i].0 + ranges[i].1]`.
    ranges: Vec<(u32, u32)>,
}

impl PoseMovers {
    pub fn new() -> PoseMovers {
        PoseMovers::default()
    }

    pub fn clear(&mut self) {
        self.boxes.clear();
        self.ranges.clear();
    }

    /// Adds the next pose, which meets `hulls`.
    pub fn push_pose(&mut self, hulls: impl IntoIterator<Item = Hull>) {
        let first = self.boxes.len();
        self.boxes.extend(hulls);
        self.ranges
            .push((first as u32, (self.boxes.len() - first) as u32));
    }

    /// How many poses it describes.
    pub fn poses(&self) -> usize {
        self.ranges.len()
    }

    /// Every pose's boxes, pose after pose.
    pub fn boxes(&self) -> &[Hull] {
        &self.boxes
    }

    /// The boxes pose `i` meets.
    pub fn of_pose(&self, i: usize) -> &[Hull] {
        let (first, count) = self.ranges[i];
        &self.boxes[first as usize..(first + count) as usize]
    }

    /// Pose `i`'s boxes as (first, count) in [`PoseMovers::boxes`].
    pub(crate) fn range(&self, i: usize) -> (u32, u32) {
        self.ranges[i]
    }

    /// An error naming `what` unless it describes exactly `poses` poses.
    pub(crate) fn check_poses(&self, what: &str, poses: usize) -> Result<()> {
        if self.ranges.len() != poses {
            return Err(Error::State(format!(
                "{what}: moving boxes given for {} poses, the batch has {poses}",
                self.ranges.len()
            )));
        }
        Ok(())
    }
}
