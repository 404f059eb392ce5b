//! Transport cost: `cargo bench -p common --bench transport`.
//!
//! Through the real endpoints (the learner's hub, the actor's link) in one
//! process: a weights message of the default model from `Hub::publish` until
//! the actor holds the decoded policy (SHA-256 and burn decoding included,
//! and measured alone), and pdp20 trajectory batches of 32 instances from
//! `Link::send` into the learner's inbox, over iceoryx2 and over gRPC on
//! 127.0.0.1. Medians; a shared machine is noisy, so compare rows of one run.

use policy::sampling::ActorBatch;
use policy::weights::{policy_from_bytes, policy_to_bytes};
use policy::{Backend, Policy, PolicyConfig};
use problem::{Generator, ProblemClass};
use prost::Message;
use proto::v1;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};
use transport::wire::{batch_to_wire, model_to_wire};
use transport::{Hub, Link, grpc, ipc, verify_weights, weights_message};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// A feasible pdp20 batch of 32 instances with 10 rollouts each.
fn batch(run: &str) -> v1::TrajectoryBatch {
    let class: ProblemClass = "pdp20-cluster".parse().unwrap();
    let instances: Vec<_> = Generator::new(class, 5).take(32).collect();
    let tour: Vec<usize> = (1..=20).collect();
    let rows = 32 * 10;
    let b = ActorBatch {
        actor_id: 0,
        worker_id: 0,
        weights_version: 0,
        per_instance: 10,
        actions: vec![tour.clone(); rows],
        behaviour_log_prob: vec![-10.0; rows],
        costs: instances
            .iter()
            .flat_map(|i| std::iter::repeat_n(problem::tour_cost(i, &tour), 10))
            .collect(),
        instances,
        targets: Vec::new(),
    };
    batch_to_wire(&b, run, 0, 0.5)
}

fn main() {
    let rounds: usize = if std::env::args().any(|a| a == "--quick") {
        3
    } else {
        10
    };
    let device = Backend::Flex.device().unwrap();
    let cfg = PolicyConfig::default();
    let bytes = policy_to_bytes(&Policy::init(&cfg, &device, 1)).unwrap();
    let w = weights_message(0, bytes.clone(), 1, false);
    let decode: Vec<f64> = (0..rounds)
        .map(|_| {
            let t = Instant::now();
            verify_weights(&w).unwrap();
            policy_from_bytes(&cfg, bytes.clone(), &device).unwrap();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    let msg = batch("bench");
    println!(
        "weights message {:.1} MB, trajectory batch {:.1} KB (pdp20, 32 instances x 10 rollouts)",
        w.encoded_len() as f64 / 1e6,
        msg.encoded_len() as f64 / 1e3
    );
    println!("SHA-256 check + burn decode alone: {:.1} ms", median(decode));
    println!("| transport | weights: publish -> policy held (ms) | trajectory batch: send -> inbox (ms) |");
    println!("|---|---|---|");
    for transport in ["iceoryx2", "gRPC"] {
        let run = format!("bench-{}-{transport}", std::process::id()).replace("gRPC", "grpc");
        let config = v1::RunConfig {
            protocol_version: proto::PROTOCOL_VERSION,
            run: run.clone(),
            problem: "pdp20-cluster".into(),
            model: Some(model_to_wire(&cfg)),
            rollouts_per_instance: 10,
            instances_per_batch: 32,
            seed: 1,
            max_staleness: 2,
            actor_id: 0,
            session: 1,
            nonce: 0,
            symmetries: 1,
            instances_per_step: 64,
            ..Default::default()
        };
        let (hub, inbox) = Hub::new(config, w.clone(), 0, 4);
        let stop = Arc::new(AtomicBool::new(false));
        let (link, outgoing) = Link::new(Backend::Flex, 1);
        let rt = tokio::runtime::Runtime::new().unwrap();
        let mut threads = Vec::new();
        if transport == "iceoryx2" {
            threads.push(ipc::serve_learner(hub.clone(), stop.clone()).unwrap());
            threads.push(ipc::connect_actor(link.clone(), outgoing, run.clone(), Some(0), stop.clone()).unwrap());
        } else {
            let listener = rt.block_on(tokio::net::TcpListener::bind("127.0.0.1:0")).unwrap();
            let url = format!("http://{}", listener.local_addr().unwrap());
            rt.spawn(grpc::serve(
                hub.clone(),
                listener,
                grpc::ServeOptions::default(),
                std::future::pending(),
            ));
            let opts = grpc::ClientOptions {
                url,
                run: run.clone(),
                actor_id: Some(0),
                token: None,
                tls: None,
            };
            let (l, s) = (link.clone(), stop.clone());
            threads.push(std::thread::spawn(move || {
                let _ = grpc::connect_actor(l, outgoing, opts, s);
            }));
        }
        let wait = |version: u64| {
            let end = Instant::now() + Duration::from_secs(60);
            while link.held().is_none_or(|h| h.1 != version) {
                assert!(Instant::now() < end, "{transport}: weights {version} never arrived");
                std::thread::sleep(Duration::from_micros(200));
            }
        };
        wait(0);
        let weights: Vec<f64> = (1..=rounds as u64)
            .map(|v| {
                let t = Instant::now();
                hub.publish(weights_message(v, bytes.clone(), 1, false));
                wait(v);
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        let n = 20 * rounds;
        let sender = {
            let link = link.clone();
            let msg = v1::TrajectoryBatch {
                run: run.clone(),
                ..msg.clone()
            };
            std::thread::spawn(move || {
                let never = AtomicBool::new(false);
                for _ in 0..n {
                    link.send(msg.clone(), &never);
                }
            })
        };
        let mut per_batch = Vec::new();
        let mut t = Instant::now();
        for _ in 0..n {
            inbox.recv_timeout(Duration::from_secs(60)).expect("a batch");
            hub.took(msg.instances.len(), 0);
            per_batch.push(t.elapsed().as_secs_f64() * 1e3);
            t = Instant::now();
        }
        sender.join().unwrap();
        println!("| {transport} | {:.1} | {:.2} |", median(weights), median(per_batch));
        hub.finish();
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        link.finish();
        for t in threads {
            let _ = t.join();
        }
        rt.shutdown_timeout(Duration::from_millis(200));
    }
}
