//! The runtime's `bench` keys: the pipeline latency at 1 kHz in process,
//! and the round trip of one request to `stage-server` over loopback.

use super::server::{ServerConfig, ServerHandle};
use super::stage::{LinkTimeouts, Stage, TcpStage};
use super::{Runtime, RuntimeConfig, Source, StageLink, spawn_counting_display};
use crate::core::closed_loop::Script;
use crate::core::sim::scene::Scene;
use crate::core::sim::simulator::Simulator;
use std::time::{Duration, Instant};

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i.min(v.len() - 1)]
}

/// Frame produced → stage command issued, p99 and median in ms, over the
/// closed-loop frames of an in-process run with the simulated camera paced
/// at 1 kHz (`frames` frames; the first `warmup` are not counted).
pub fn pipeline_latency_ms(frames: usize, warmup: u64) -> anyhow::Result<(f64, f64)> {
    let rt = runtime()?;
    rt.block_on(async {
        let mut scene =
            Scene::preset("single").ok_or_else(|| anyhow::anyhow!("no single preset"))?;
        // A 1 kHz camera: 1 ms frames.
        scene.frame_period = 1e-3;
        let sim = Simulator::new(scene, 3)?;
        let cfg = RuntimeConfig {
            frames,
            paced_hz: Some(1000.0),
            lockstep: false,
            keep_rows: false,
            script: Script::default(),
            stage: StageLink::InProcess,
            ..RuntimeConfig::default()
        };
        let run = Runtime::start(Source::Simulator(Box::new(sim)), cfg).await?;
        let shown = spawn_counting_display(&run);
        let rep = run.finish().await?;
        shown.abort();
        let lat: Vec<f64> = rep
            .latencies_ms
            .iter()
            .filter(|(k, _)| *k >= warmup)
            .map(|(_, ms)| *ms)
            .collect();
        tracing::info!(
            "pipeline latency over {} commands; {} late frames, max lag {:.2} ms",
            lat.len(),
            rep.late_frames,
            rep.max_lag_ms
        );
        Ok((percentile(lat.clone(), 0.99), percentile(lat, 0.5)))
    })
}

/// `pipeline_latency_p99_ms` of `bench`: 3000 frames at 1 kHz, the first
/// 1000 (detection, identification, the first approach) left out.
pub fn pipeline_latency_p99_ms() -> anyhow::Result<f64> {
    Ok(pipeline_latency_ms(3000, 1000)?.0)
}

/// Median round trip of `position` requests to a stage server over
/// loopback TCP, ms (`n` requests after a warm-up).
pub fn stage_roundtrip_ms_n(n: usize) -> anyhow::Result<f64> {
    let rt = runtime()?;
    rt.block_on(async {
        let server = ServerHandle::bind("127.0.0.1:0", ServerConfig::default()).await?;
        let mut st = TcpStage::new(
            &server.addr().to_string(),
            LinkTimeouts {
                request: Duration::from_secs(1),
                ..LinkTimeouts::default()
            },
        )?;
        st.connect().await?;
        for _ in 0..100 {
            st.position(0.0).await?;
        }
        let mut t = Vec::with_capacity(n);
        for _ in 0..n {
            let t0 = Instant::now();
            st.position(0.0).await?;
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        drop(st);
        server.kill().await;
        Ok(percentile(t, 0.5))
    })
}

/// `stage_roundtrip_ms` of `bench`: median over 2000 requests.
pub fn stage_roundtrip_ms() -> anyhow::Result<f64> {
    stage_roundtrip_ms_n(2000)
}
