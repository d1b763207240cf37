//! Encoding: a [`Snapshot`] as the bytes of a checkpoint file, sealed with their CRC-32
//! (the layout is in the `checkpoint` module docs).

use std::io::{self, Write};

use warpzone_common::batch::ObsShape;
use warpzone_common::nstep::StepEnd;

use super::format::{Crc, FORMAT_VERSION, MAGIC};
use crate::table::Snapshot;

/// Writes `snap` to `inner`, then the CRC-32 of everything written before it (not itself
/// checksummed), and hands `inner` back unflushed.
pub(super) fn write_sealed<W: Write>(inner: W, snap: &Snapshot) -> io::Result<W> {
    let mut w = Crc {
        inner,
        hasher: crc32fast::Hasher::new(),
    };
    write_body(&mut w, snap)?;
    let crc = w.hasher.clone().finalize();
    let mut inner = w.inner;
    inner.write_all(&crc.to_le_bytes())?;
    Ok(inner)
}

fn write_body<W: Write>(w: &mut W, snap: &Snapshot) -> io::Result<()> {
    let shape = snap.shape.unwrap_or(ObsShape {
        stack: 0,
        height: 0,
        width: 0,
    });
    w.write_all(MAGIC)?;
    w.write_all(&FORMAT_VERSION.to_le_bytes())?;
    for v in [shape.stack, shape.height, shape.width] {
        w.write_all(&(v as u32).to_le_bytes())?;
    }
    for v in [
        snap.next_key,
        snap.counts.inserts,
        snap.counts.deletes,
        snap.counts.samples,
    ] {
        w.write_all(&v.to_le_bytes())?;
    }
    w.write_all(&snap.max_priority.to_le_bytes())?;
    w.write_all(&(snap.frames.len() as u64).to_le_bytes())?;
    for (id, data) in &snap.frames {
        w.write_all(&id.to_le_bytes())?;
        w.write_all(&(data.len() as u32).to_le_bytes())?;
        w.write_all(data)?;
    }
    w.write_all(&(snap.items.len() as u64).to_le_bytes())?;
    for it in &snap.items {
        w.write_all(&it.key.to_le_bytes())?;
        w.write_all(&it.action.to_le_bytes())?;
        w.write_all(&it.ret.to_le_bytes())?;
        w.write_all(&it.discount.to_le_bytes())?;
        w.write_all(&it.policy_version.to_le_bytes())?;
        w.write_all(&it.priority.to_le_bytes())?;
        w.write_all(&it.times_sampled.to_le_bytes())?;
        w.write_all(&(it.frames.len() as u16).to_le_bytes())?;
        for id in &it.frames {
            w.write_all(&id.to_le_bytes())?;
        }
    }
    w.write_all(&(snap.streams.len() as u64).to_le_bytes())?;
    for st in &snap.streams {
        for v in [st.stream_id, st.episode_id, st.next_step, st.window_base] {
            w.write_all(&v.to_le_bytes())?;
        }
        w.write_all(&len32(st.window.len())?.to_le_bytes())?;
        for id in &st.window {
            w.write_all(&id.to_le_bytes())?;
        }
        w.write_all(&len32(st.pending.len())?.to_le_bytes())?;
        for p in &st.pending {
            w.write_all(&p.t.to_le_bytes())?;
            w.write_all(&p.action.to_le_bytes())?;
            w.write_all(&p.reward.to_le_bytes())?;
            let end: u8 = match p.end {
                StepEnd::Continue => 0,
                StepEnd::Terminated => 1,
                StepEnd::Truncated => 2,
            };
            w.write_all(&[end])?;
            w.write_all(&p.policy_version.to_le_bytes())?;
            w.write_all(&[u8::from(p.priority.is_some())])?;
            w.write_all(&p.priority.unwrap_or(0.0).to_le_bytes())?;
        }
    }
    w.write_all(&(snap.recent.len() as u64).to_le_bytes())?;
    for r in &snap.recent {
        w.write_all(&r.stream_id.to_le_bytes())?;
        w.write_all(&len32(r.chunks.len())?.to_le_bytes())?;
        for c in &r.chunks {
            for v in [c.episode_id, c.first_step, c.steps] {
                w.write_all(&v.to_le_bytes())?;
            }
            w.write_all(&c.fingerprint.to_le_bytes())?;
        }
    }
    Ok(())
}

fn len32(n: usize) -> io::Result<u32> {
    u32::try_from(n).map_err(|_| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("a list of {n} entries is too long for a checkpoint"),
        )
    })
}
