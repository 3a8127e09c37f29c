//! Views that many clients of one scene render: its camera presets, the view every new session
//! opens with, a studio's batch of lighting variations from one camera. [`SharedViews`] keeps
//! their visibilities, so that one client's rasterization serves every other client's frame of
//! that view, which is only shaded: the same frame, bit for bit.
//!
//! Admission is on the second sighting: a view is kept only when a frame finds it that some
//! earlier frame (another client's, or the same one-off request's) also had to find. A session's
//! orbit passes through views no other frame will see, and those stay its own (found into its own
//! buffers, which it reuses from one view to the next); the views clients share are found twice
//! and then kept. Kept views are held to a byte budget, the least recently used going first.
//!
//! A mesh is known by its slices' addresses and lengths, as in [`super::RasterCache`]: every mesh
//! rasterized through one `SharedViews` must keep its memory unchanged for as long as the
//! `SharedViews` lives (a scene holds both, and its meshes do not change).

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use protocol::Camera;

use super::{new_frame, rasterize, CacheKey, Frame, RasterMesh, Samples, Visibility, DRAWING};

/// Views found once and not kept, remembered (as keys only) so that a second sighting admits
/// them.
const SIGHTINGS: usize = 64;

/// Visibilities of the views more than one frame needed, shared by every client of a scene.
#[derive(Debug)]
pub struct SharedViews {
    budget: usize,
    inner: Mutex<Inner>,
}

#[derive(Debug, Default)]
struct Inner {
    /// Kept views, each with the clock reading of its last use.
    kept: Vec<(CacheKey, Arc<Visibility>, u64)>,
    /// Views found but not kept, most recent last.
    sighted: VecDeque<CacheKey>,
    bytes: usize,
    clock: u64,
    hits: u64,
}

impl SharedViews {
    /// Keeps views' visibilities up to `budget` bytes in all.
    pub fn new(budget: usize) -> Self {
        Self {
            budget,
            inner: Mutex::default(),
        }
    }

    /// Bytes the kept visibilities hold (at most the budget).
    pub fn bytes(&self) -> usize {
        self.lock().bytes
    }

    /// Views kept.
    pub fn views(&self) -> usize {
        self.lock().kept.len()
    }

    /// Frames served from a kept view so far.
    pub fn hits(&self) -> u64 {
        self.lock().hits
    }

    /// A panic while it was held left nothing half-written: entries go in whole.
    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The kept visibility of `key`, marked as just used.
    pub(super) fn get(&self, key: &CacheKey) -> Option<Arc<Visibility>> {
        let mut inner = self.lock();
        inner.clock += 1;
        let clock = inner.clock;
        let found = inner
            .kept
            .iter_mut()
            .find(|(k, ..)| k == key)
            .map(|(_, v, used)| {
                *used = clock;
                v.clone()
            });
        if found.is_some() {
            inner.hits += 1;
        }
        found
    }

    /// Whether a frame that has to find `key` should keep it for others: yes on its second
    /// sighting (the first is remembered).
    fn admits(&self, key: &CacheKey) -> bool {
        let mut inner = self.lock();
        if let Some(at) = inner.sighted.iter().position(|k| k == key) {
            inner.sighted.remove(at);
            return true;
        }
        if inner.sighted.len() == SIGHTINGS {
            inner.sighted.pop_front();
        }
        inner.sighted.push_back(key.clone());
        false
    }

    /// `visibility`, just found for `key`: kept when [`Self::admits`] says so and it fits the
    /// budget, the least recently used views making room.
    pub(super) fn offer(&self, key: &CacheKey, visibility: &Arc<Visibility>) {
        if self.admits(key) {
            self.keep(key, visibility);
        }
    }

    fn keep(&self, key: &CacheKey, visibility: &Arc<Visibility>) {
        let size = visibility.bytes();
        if size > self.budget {
            return;
        }
        let mut inner = self.lock();
        if inner.kept.iter().any(|(k, ..)| k == key) {
            return;
        }
        while inner.bytes + size > self.budget {
            let oldest = (0..inner.kept.len())
                .min_by_key(|&i| inner.kept[i].2)
                .expect("bytes over zero are some view's");
            let (_, v, _) = inner.kept.swap_remove(oldest);
            inner.bytes -= v.bytes();
        }
        inner.clock += 1;
        let clock = inner.clock;
        inner.kept.push((key.clone(), visibility.clone(), clock));
        inner.bytes += size;
    }
}

/// [`rasterize`] for a frame with no cache of its own (a one-off request): from `shared`'s kept
/// visibility of the view when it has one, else found, and kept when `shared` admits the view.
/// The same frame as [`rasterize`], bit for bit.
pub fn rasterize_through(
    shared: &SharedViews,
    mesh: RasterMesh,
    radiance: &[[f32; 3]],
    camera: &Camera,
    samples: Samples,
) -> Frame {
    let key = CacheKey::of(mesh, camera, samples);
    if let Some(v) = shared.get(&key) {
        return v.shade(mesh.triangles, radiance);
    }
    if !shared.admits(&key) {
        return rasterize(mesh, radiance, camera, samples);
    }
    let mut visibility = Visibility::default();
    let frame = new_frame(
        mesh,
        Some(radiance),
        camera,
        samples,
        Some(&mut visibility),
        DRAWING,
    );
    shared.keep(&key, &Arc::new(visibility));
    frame
}
