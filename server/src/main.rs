//! `spectravol`: the HTTP service (`serve`), a one-frame renderer for scripts (`render`) and a health probe
//! (`health`).

use clap::Parser;
use spectravol_server::config::{host_name, Cli, Command, HealthArgs, LimitArgs, RenderArgs, ServeArgs};
use spectravol_server::formats::datadir::DataDir;
use spectravol_server::formats::ReadLimits;
use spectravol_server::service::backend::default_backends;
use spectravol_server::service::builtins::{builtin_datasets, register_builtins, register_data_dir};
use spectravol_server::service::datasets::DatasetStore;
use spectravol_server::service::job::Progress;
use spectravol_server::service::materials::OpticsLibrary;
use spectravol_server::service::store_dir::StoreDir;
use spectravol_server::AppState;
use std::io::{IsTerminal, Write};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tracing_subscriber::EnvFilter;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Serve(args) => serve(args),
        Command::Render(args) => render(args),
        Command::Health(args) => health(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("spectravol: {e}");
            ExitCode::FAILURE
        }
    }
}

fn health(args: HealthArgs) -> Result<(), String> {
    let status = spectravol_server::health_check::check(&args.url, args.timeout()?)?;
    println!("{} {status}", args.url);
    Ok(())
}

fn build_state(limits: &LimitArgs, data_dir: Option<DataDir>, store_dir: Option<StoreDir>) -> Result<AppState, String> {
    let limits = limits.to_limits()?;
    let store = Arc::new(match store_dir {
        Some(dir) => {
            let root = dir.root().display().to_string();
            let store =
                DatasetStore::with_store_dir(limits.memory_budget_bytes, dir).with_max_uploads(limits.max_datasets);
            tracing::info!(dir = %root, datasets = store.stats().datasets, "store directory indexed");
            store
        }
        None => DatasetStore::new(limits.memory_budget_bytes).with_max_uploads(limits.max_datasets),
    });
    let n = register_builtins(&store, builtin_datasets());
    if let Some(dir) = data_dir {
        let read_limits = ReadLimits {
            max_bytes: limits.max_upload_bytes,
            max_voxels: limits.memory_budget_bytes / 2,
            max_dim: limits.max_dim,
        };
        let root = dir.root().display().to_string();
        let files = register_data_dir(&store, Arc::new(dir), read_limits);
        tracing::info!(dir = %root, files, "data directory loaded");
    }
    tracing::info!(
        builtins = n,
        budget_mib = limits.memory_budget_bytes >> 20,
        "dataset store ready"
    );
    let materials = Arc::new(OpticsLibrary::default());
    let backends = default_backends(materials.clone(), limits.memory_budget_bytes);
    AppState::new(limits, store, backends, materials).map_err(|e| format!("cannot start the render worker: {e}"))
}

fn serve(args: ServeArgs) -> Result<(), String> {
    let data_dir = match &args.data_dir {
        Some(dir) => {
            std::fs::create_dir_all(dir).map_err(|e| format!("data dir {}: {e}", dir.display()))?;
            Some(DataDir::open(dir).map_err(|e| format!("data dir: {e}"))?)
        }
        None => None,
    };
    let store_dir = match &args.store_dir {
        Some(dir) => Some(StoreDir::open(dir).map_err(|e| format!("store dir {}: {e}", dir.display()))?),
        None => None,
    };
    let connections = args.connections.to_limits()?;
    let access = args.access.to_policy()?;
    if !access.has_tokens() && !args.addr.ip().is_loopback() {
        tracing::warn!(
            addr = %args.addr,
            "listening beyond loopback without --token: anyone who reaches the port can upload and delete datasets"
        );
    }
    let served_by = args.served_by.clone().unwrap_or_else(host_name);
    let state = build_state(&args.limits, data_dir, store_dir)?.with_served_by(&served_by)?;
    let info = state.worker.info();
    if info.cpu_fallback {
        tracing::warn!(adapter = %info.adapter, "no GPU adapter: rendering on the CPU reference renderer");
    } else if info.auto_renderer == "cpu" {
        tracing::info!(
            adapter = %info.adapter,
            adapter_kind = info.adapter_kind,
            "the only GPU adapter is a software one: renderer auto uses the CPU renderer (faster on the same cores); \
             renderer gpu still reaches the adapter"
        );
    } else {
        tracing::info!(
            adapter = %info.adapter,
            adapter_kind = info.adapter_kind,
            backend = %info.backend_api,
            "rendering on the GPU"
        );
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("tokio runtime: {e}"))?;
    let result = runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(args.addr)
            .await
            .map_err(|e| format!("cannot listen on {}: {e}", args.addr))?;
        let local = listener.local_addr().map_err(|e| e.to_string())?;
        tracing::info!(
            addr = %local,
            served_by = %served_by,
            max_connections = connections.max_connections,
            header_read_timeout_s = connections.header_read_timeout.as_secs_f64(),
            idle_timeout_s = connections.idle_timeout.as_secs_f64(),
            "listening"
        );
        let router = spectravol_server::api::routes::app_with_access(state, access);
        spectravol_server::serve::serve(listener, router, connections, shutdown_signal())
            .await
            .map_err(|e| format!("server error: {e}"))?;
        tracing::info!("shut down");
        Ok(())
    });
    // Blocking work still running (an upload being decoded) is not waited for: the shutdown deadline has passed.
    runtime.shutdown_timeout(Duration::from_millis(100));
    result
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM; requests in flight then have `--shutdown-timeout-s` to finish.
async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::error!("cannot listen for Ctrl-C: {e}");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::error!("cannot listen for SIGTERM: {e}");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("SIGINT: shutting down"),
        _ = term => tracing::info!("SIGTERM: shutting down"),
    }
}

fn render(args: RenderArgs) -> Result<(), String> {
    let scene = std::fs::read(&args.scene).map_err(|e| format!("{}: {e}", args.scene.display()))?;
    let state = build_state(&args.limits, None, None)?;
    // Only for the progress line; the real parse (with field-named errors) happens in render_scene.
    let size = serde_json::from_slice::<serde_json::Value>(&scene).unwrap_or_default();
    let (w, h) = (
        size["width"].as_u64().unwrap_or(0),
        size["height"].as_u64().unwrap_or(0),
    );

    // Progress: a bar of finished rows (the CPU renderer reports rows as they finish; the GPU renders in one
    // dispatch, so its bar fills at the end), shown once a frame takes over a second.
    let progress = Progress::default();
    let done = Arc::new(AtomicBool::new(false));
    let ticker = {
        let (done, progress) = (done.clone(), progress.clone());
        std::thread::spawn(move || {
            let started = Instant::now();
            let mut shown = false;
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(250));
                if started.elapsed() > Duration::from_secs(1) && !done.load(Ordering::Relaxed) {
                    let fraction = if h > 0 {
                        (progress.rows() as f64 / h as f64).min(1.0)
                    } else {
                        0.0
                    };
                    let filled = (fraction * 30.0).round() as usize;
                    eprint!(
                        "\rrendering {w}x{h} [{}{}] {:3.0}% {:.1} s",
                        "#".repeat(filled),
                        ".".repeat(30 - filled),
                        fraction * 100.0,
                        started.elapsed().as_secs_f64()
                    );
                    let _ = std::io::stderr().flush();
                    shown = true;
                }
            }
            if shown {
                eprintln!();
            }
        })
    };
    let result = spectravol_server::api::scene_file::render_scene(&state, &scene, &progress);
    done.store(true, Ordering::Relaxed);
    let _ = ticker.join();
    let (out, png) = result.map_err(|e| format!("{}: {}", args.scene.display(), e.to_json()))?;
    std::fs::write(&args.output, &png).map_err(|e| format!("{}: {e}", args.output.display()))?;
    eprintln!(
        "wrote {} ({w}x{h}, {} in {:.1} ms)",
        args.output.display(),
        out.renderer,
        out.render_time.as_secs_f64() * 1e3
    );
    Ok(())
}
