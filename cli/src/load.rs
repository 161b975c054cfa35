//! `3dcrypt load`: N concurrent image users rendering one small volume
//! through both servers on loopback. Every image is checked bit for bit
//! against the integer reference; the report gives throughput, latency
//! percentiles (nearest rank) and each server's peak resident memory
//! (sampled every 20 ms from /proc).

use std::{
    sync::{
        Arc,
        atomic::{AtomicBool, AtomicU64, Ordering},
    },
    time::{Duration, Instant},
};

use anyhow::{Context, Result, bail};
use crypt3d_format::Layout;
use crypt3d_protocol::{os_rng, outsourcer};
use crypt3d_render::{
    Camera, Projection, RenderOptions, View, messages::ColourPredecryption, render_integer,
};
use crypt3d_services::{
    client::{UserClient, block_on},
    deploy::Deployment,
};
use serde_json::json;

use crate::{args::LoadArgs, progress::Progress, servers::Server};

/// Resident memory of a process, in bytes (0 where /proc has none).
fn rss(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|k| k.parse::<u64>().ok())
        })
        .map_or(0, |k| k * 1024)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Runs the load test.
pub fn run(a: &LoadArgs, progress: &Progress) -> Result<()> {
    if a.users.is_empty() || a.users.iter().any(|&n| n == 0 || n > 256) {
        bail!("--users takes counts between 1 and 256");
    }
    if a.renders == 0 || a.size < 2 || a.size > 128 || a.image == 0 || a.image > 512 {
        bail!("--renders ≥ 1, --size 2..=128 and --image 1..=512");
    }
    load_with(a, crypt3d_protocol::key_size(a.modulus_bits)?, progress)
}

fn load_with(a: &LoadArgs, size: crypt3d_protocol::KeySize, progress: &Progress) -> Result<()> {
    let (_tmp, root) = load_dir(a.out.as_deref())?;
    let mut rng = os_rng()?;
    let sp = progress.spinner("setting up the deployment");
    let dep = Deployment::create(
        &root,
        size,
        (crypt3d_core::PrimeKind::Safe, crypt3d_core::Profile::Full),
        &["127.0.0.1".to_string()],
        &mut rng,
    )?;
    let max_users = *a.users.iter().max().unwrap_or(&1);
    let (public, private) = start_servers(&dep, a, max_users, &root)?;
    let names: Vec<String> = (0..max_users).map(|i| format!("u{i}")).collect();
    let (v, layout) = enrol_and_upload(&dep, a, (&public, &private), &names, &root, &mut rng)?;
    let view = View {
        camera: Camera::orbit(
            v.extent(),
            30.0,
            20.0,
            1.1,
            Projection::Perspective {
                fov_y_degrees: 40.0,
            },
        ),
        width: a.image,
        height: a.image,
        step: 1.0,
    };
    let mode = ColourPredecryption::default_for(layout);
    let reference = Arc::new(render_integer(&v, &view, &RenderOptions::default())?);
    sp.finish_and_clear();
    if !a.json {
        print_header(a, layout);
    }
    for &n in &a.users {
        let r = round(
            &names[..n.min(names.len())],
            &dep,
            (&public, &private),
            (view, mode, &reference),
            a.renders,
        )?;
        report_round(a, n, layout, r)?;
    }
    Ok(())
}

/// Where the deployment lives: `out` (which must be empty) or a temporary
/// directory, removed with the guard returned.
fn load_dir(
    out: Option<&std::path::Path>,
) -> Result<(Option<tempfile::TempDir>, std::path::PathBuf)> {
    let (tmp, root) = match out {
        Some(d) => {
            if d.exists() && std::fs::read_dir(d)?.next().is_some() {
                bail!("{} is not empty", d.display());
            }
            (None, d.to_path_buf())
        }
        None => {
            let t = tempfile::Builder::new().prefix("3dcrypt-load-").tempdir()?;
            let root = t.path().to_path_buf();
            (Some(t), root)
        }
    };
    std::fs::create_dir_all(&root)?;
    Ok((tmp, root))
}

/// Both servers, with caps that let every user's renders queue at once.
fn start_servers(
    dep: &Deployment,
    a: &LoadArgs,
    max_users: usize,
    root: &std::path::Path,
) -> Result<(Server, Server)> {
    let jobs = a.concurrent_jobs.to_string();
    let per_user = (a.renders + 1).to_string();
    let queued = (max_users * 2 + 8).to_string();
    let mut pub_args = vec![
        "--concurrent-jobs",
        &jobs,
        "--jobs-per-user",
        &per_user,
        "--max-queued",
        &queued,
    ];
    if let Some(db) = &a.db {
        pub_args.extend(["--db", db.as_str()]);
    }
    let public = Server::start(
        "public",
        &dep.public_dir(),
        &pub_args,
        &root.join("public.log"),
    )?;
    let private = Server::start(
        "private",
        &dep.private_dir(),
        &["--public", &public.url, "--concurrent-jobs", &jobs],
        &root.join("private.log"),
    )?;
    Ok((public, private))
}

/// Enrols the owner `alice` and the image users `names`, then packs the
/// phantom as alice's and uploads it for all of them. The plain volume
/// (the reference is rendered from it) and its layout.
fn enrol_and_upload(
    dep: &Deployment,
    a: &LoadArgs,
    (public, private): (&Server, &Server),
    names: &[String],
    root: &std::path::Path,
    rng: &mut crypt3d_protocol::Rng,
) -> Result<(crypt3d_render::Classified, Layout)> {
    let alice_dir = block_on(dep.enrol("alice", (&public.url, None), rng))??;
    for n in names {
        block_on(dep.enrol(n, (&public.url, Some(&private.url)), rng))??;
    }
    let outsourcer::Prepared {
        volume: v,
        metadata: meta,
        ..
    } = outsourcer::prepare(
        &outsourcer::Source::Phantom(a.size),
        &outsourcer::Looks::default(),
    )?;
    let layout: Layout = a.layout.into();
    let packed = root.join("volume.3dcv");
    outsourcer::pack(
        &v,
        &alice_dir,
        ("alice", outsourcer::Ingest::TwoStage),
        layout,
        &meta,
        &packed,
        rng,
        |_, _| {},
    )?;
    let alice = UserClient::new(alice_dir.dir(), &public.url, None)?;
    block_on(alice.upload("load", &packed, names, false))??;
    Ok((v, layout))
}

fn print_header(a: &LoadArgs, layout: Layout) {
    println!(
        "{}³ {} volume, {}² images, {}-bit n, {} render(s) per user, {} job(s) at once per server",
        a.size,
        layout.name(),
        a.image,
        a.modulus_bits,
        a.renders,
        a.concurrent_jobs
    );
    println!(
        "{:>5} {:>8} {:>9} {:>11} {:>9} {:>9} {:>12} {:>13} {:>7}",
        "users",
        "renders",
        "wall s",
        "renders/s",
        "p50 ms",
        "p99 ms",
        "public MiB",
        "private MiB",
        "exact"
    );
}

/// One round's line (or JSON object); an error if an image was not
/// bit-exact.
fn report_round(a: &LoadArgs, n: usize, layout: Layout, r: Round) -> Result<()> {
    let (wall, mut lat, exact, peaks) = (r.wall, r.latencies_ms, r.exact, r.peak_rss);
    lat.sort_by(f64::total_cmp);
    let total = lat.len();
    let mib = |b: u64| b as f64 / f64::from(1u32 << 20);
    let (p50, p99) = (percentile(&lat, 50.0), percentile(&lat, 99.0));
    let (pm, qm) = (mib(peaks[0]), mib(peaks[1]));
    if a.json {
        println!(
            "{}",
            json!({
                "users": n, "renders": total, "wall_s": wall, "renders_per_s": total as f64 / wall,
                "p50_ms": p50, "p99_ms": p99, "public_peak_mib": pm, "private_peak_mib": qm,
                "exact": exact, "size": a.size, "image": a.image, "layout": layout.name(),
                "modulus_bits": a.modulus_bits, "concurrent_jobs": a.concurrent_jobs,
            })
        );
    } else {
        println!(
            "{n:>5} {total:>8} {wall:>9.2} {:>11.2} {p50:>9.0} {p99:>9.0} {pm:>12.1} {qm:>13.1} {:>7}",
            total as f64 / wall,
            format!("{exact}/{total}")
        );
    }
    if exact != total {
        bail!("{} of {total} images were not bit-exact", total - exact);
    }
    Ok(())
}

/// What one round of `load` measured.
struct Round {
    wall: f64,
    latencies_ms: Vec<f64>,
    exact: usize,
    /// The servers' peak resident memory, public then private (bytes).
    peak_rss: [u64; 2],
}

/// One round: each of `users` renders `renders` times at once through the
/// clouds, each image compared with `reference`, the servers' memory
/// sampled every 20 ms.
fn round(
    users: &[String],
    dep: &Deployment,
    (public, private): (&Server, &Server),
    (view, mode, reference): (View, ColourPredecryption, &Arc<crypt3d_render::Image>),
    renders: usize,
) -> Result<Round> {
    let stop = Arc::new(AtomicBool::new(false));
    let peaks = Arc::new([AtomicU64::new(0), AtomicU64::new(0)]);
    let (pp, qp) = (public.pid(), private.pid());
    let sampler = {
        let (stop, peaks) = (stop.clone(), peaks.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                peaks[0].fetch_max(rss(pp), Ordering::Relaxed);
                peaks[1].fetch_max(rss(qp), Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    let t = Instant::now();
    let mut threads = Vec::new();
    for name in users {
        let c = UserClient::new(dep.user_dir(name).dir(), &public.url, Some(&private.url))?;
        let reference = reference.clone();
        threads.push(std::thread::spawn(move || -> Result<Vec<(f64, bool)>> {
            let mut out = Vec::new();
            for _ in 0..renders {
                let t = Instant::now();
                let img = block_on(c.render("load", view, mode, [0; 3], |_, _, _| {}))??;
                out.push((t.elapsed().as_secs_f64() * 1e3, img == *reference));
            }
            Ok(out)
        }));
    }
    let mut latencies_ms = Vec::new();
    let mut exact = 0usize;
    for th in threads {
        for (ms, ok) in th
            .join()
            .map_err(|_| anyhow::anyhow!("a client thread panicked"))?
            .context("a render failed")?
        {
            latencies_ms.push(ms);
            exact += usize::from(ok);
        }
    }
    let wall = t.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    let _ = sampler.join();
    Ok(Round {
        wall,
        latencies_ms,
        exact,
        peak_rss: [
            peaks[0].load(Ordering::Relaxed),
            peaks[1].load(Ordering::Relaxed),
        ],
    })
}
