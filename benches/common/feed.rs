//! The daemon's loop over a recorded event stream, shared by the `pipeline` benchmark and
//! `examples/pipeline_profile.rs` so that both measure the same work.

use rims_core::nav::{LiveEstimate, LivePipeline};
use rims_sim::SimEvent;

/// Push every event into `live` and poll every estimate after each push (as the daemon's live
/// thread does), handing each to `each`.
#[inline(always)]
pub fn feed(live: &mut LivePipeline, events: &[SimEvent], mut each: impl FnMut(&LiveEstimate)) {
    for ev in events {
        match ev {
            SimEvent::Imu(id, s) => live.push_imu(*id, s),
            SimEvent::Encoder(s) => live.push_encoder(s),
            SimEvent::Platforms(s) => live.push_platforms(s),
            SimEvent::ControlPoint(s) => live.push_control_point(s),
            SimEvent::Truth(_) => {}
        }
        while let Some(e) = live.poll_ref() {
            each(e);
        }
    }
}
