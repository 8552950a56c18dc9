//! The networks' input of the last few control steps side by side (observation stacking, as
//! Mnih et al. 2015 stack Atari frames), for a policy that acts on one observation at a time.
//!
//! Why: a range sector is 15 deg wide, so one observation places a riser only to within its
//! sector (about 0.5 m sideways at 2 m), too coarsely to tell a pass that clears the hull from
//! one that clips it; how fast the sector's reading falls as the vehicle drives tells the
//! bearing within it (the range rate is `-v cos(bearing)`). Two frames carry that rate. Each
//! frame is the input mapping's output ([`super::dsac::NetworkInput`]), newest first; an
//! episode's first step fills every slot with its own frame, so a stacked network needs no
//! history it cannot have. Only observations are read: nothing a real vehicle lacks.

/// Whether a setting of `frames` stacks nothing (for configs that write it only when set).
pub(crate) fn is_one_frame(frames: &usize) -> bool {
    *frames == 1
}

/// The last `frames` frames of each of `rows` rows (envs, or one policy's episode).
#[derive(Clone, Debug, PartialEq)]
pub struct FrameStack {
    frames: usize,
    frame_len: usize,
    /// Row-major: each row's `frames * frame_len` values, its newest frame first.
    stacks: Vec<f32>,
}

impl FrameStack {
    /// Stacks of `frames` frames of `frame_len` values for `rows` rows, all zero until each
    /// row's first [`FrameStack::push`] (which must say `fresh`).
    pub fn new(frames: usize, frame_len: usize, rows: usize) -> FrameStack {
        let frames = frames.max(1);
        FrameStack {
            frames,
            frame_len,
            stacks: vec![0.0; rows * frames * frame_len],
        }
    }

    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Values of one stacked input.
    pub fn stacked_len(&self) -> usize {
        self.frames * self.frame_len
    }

    /// Makes `frame` row `row`'s newest, the older ones shifted back and the oldest dropped;
    /// `fresh` (an episode's first step) fills every slot with it instead.
    pub fn push(&mut self, row: usize, frame: &[f32], fresh: bool) {
        debug_assert_eq!(frame.len(), self.frame_len);
        let (len, frame_len) = (self.stacked_len(), self.frame_len);
        let stack = &mut self.stacks[row * len..(row + 1) * len];
        if fresh {
            for slot in stack.chunks_exact_mut(frame_len) {
                slot.copy_from_slice(frame);
            }
        } else {
            stack.copy_within(0..len - frame_len, frame_len);
            stack[..frame_len].copy_from_slice(frame);
        }
    }

    /// Row `row`'s stacked input, its newest frame first.
    pub fn row(&self, row: usize) -> &[f32] {
        let len = self.stacked_len();
        &self.stacks[row * len..(row + 1) * len]
    }

    /// The stacked input `row` would have with `frame` pushed, appended to `out`, the stack
    /// left as it is (a truncated episode's last observation, which only bootstraps a value).
    pub fn peek(&self, row: usize, frame: &[f32], out: &mut Vec<f32>) {
        out.extend_from_slice(frame);
        out.extend_from_slice(&self.row(row)[..self.stacked_len() - self.frame_len]);
    }

    /// Applies `per_frame` to each frame of a stacked input of `frames` frames (the mirror
    /// image of a stack is the stack of the frames' mirror images).
    pub fn each_frame(values: &mut [f32], frames: usize, mut per_frame: impl FnMut(&mut [f32])) {
        let frames = frames.max(1);
        let frame_len = values.len() / frames;
        for frame in values.chunks_exact_mut(frame_len) {
            per_frame(frame);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Worked by hand: frames of 2 values, 3 deep, two rows kept apart.
    #[test]
    fn frames_shift_newest_first_and_an_episode_starts_full() {
        let mut s = FrameStack::new(3, 2, 2);
        s.push(0, &[1.0, 2.0], true);
        s.push(1, &[9.0, 9.0], true);
        assert_eq!(s.row(0), &[1.0, 2.0, 1.0, 2.0, 1.0, 2.0]);
        s.push(0, &[3.0, 4.0], false);
        assert_eq!(s.row(0), &[3.0, 4.0, 1.0, 2.0, 1.0, 2.0]);
        s.push(0, &[5.0, 6.0], false);
        assert_eq!(s.row(0), &[5.0, 6.0, 3.0, 4.0, 1.0, 2.0]);
        let mut out = vec![-1.0];
        s.peek(0, &[7.0, 8.0], &mut out);
        assert_eq!(out, [-1.0, 7.0, 8.0, 5.0, 6.0, 3.0, 4.0]);
        assert_eq!(s.row(0), &[5.0, 6.0, 3.0, 4.0, 1.0, 2.0], "peek leaves it");
        s.push(0, &[0.5, 0.5], true);
        assert_eq!(s.row(0), &[0.5; 6], "a new episode forgets the last one");
        assert_eq!(s.row(1), &[9.0; 6], "rows are apart");
        let mut v = [1.0, 2.0, 3.0, 4.0];
        FrameStack::each_frame(&mut v, 2, |f| f.reverse());
        assert_eq!(v, [2.0, 1.0, 4.0, 3.0]);
    }
}
