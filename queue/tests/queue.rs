//! The queue against a real NATS JetStream cluster: `CRYPT3D_TEST_NATS`
//! names its client URLs, comma-separated (`scripts/start-nats.sh` starts
//! three nodes on loopback and prints them). Without it these tests skip,
//! saying so. Each test has a stream of its own, removed at its end.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::{Duration, Instant};

use crypt3d_queue::{JobEvent, Queue, QueueConfig, Task};

/// The cluster's URLs, or `None` (the test then skips).
fn cluster() -> Option<Vec<String>> {
    match std::env::var("CRYPT3D_TEST_NATS") {
        Ok(v) if !v.is_empty() => Some(v.split(',').map(String::from).collect()),
        _ => {
            eprintln!("skipping: CRYPT3D_TEST_NATS names no NATS cluster");
            None
        }
    }
}

/// A queue of its own for `test`, acknowledgements due within `ack_wait`.
async fn queue(urls: Vec<String>, test: &str, ack_wait: Duration, max_deliver: i64) -> Queue {
    let name = format!("T{}_{test}", std::process::id());
    let mut c = QueueConfig::new(urls, &name);
    c.ack_wait = ack_wait;
    c.max_deliver = max_deliver;
    Queue::connect(&c).await.unwrap()
}

fn task(job: &str, index: u32) -> Task {
    Task {
        job: job.into(),
        index,
        first_slot: u64::from(index) * 64,
        slots: 64,
    }
}

#[tokio::test]
async fn tasks_are_delivered_until_acknowledged_and_each_result_counts_once() {
    let Some(urls) = cluster() else { return };
    let q = queue(urls, "acked", Duration::from_secs(30), 5).await;
    for i in 0..3 {
        q.publish(&task("job1", i)).await.unwrap();
    }
    assert_eq!(q.queued().await.unwrap(), 3);
    let mut seen = Vec::new();
    while let Some(d) = q.next(Duration::from_secs(2)).await.unwrap() {
        assert_eq!(d.delivered(), 1);
        let t = d.task().clone();
        assert!(q.record(&t.job, t.index, b"piece").await.unwrap());
        d.ack().await.unwrap();
        seen.push(t.index);
    }
    seen.sort();
    assert_eq!(seen, [0, 1, 2]);
    assert_eq!(
        q.queued().await.unwrap(),
        0,
        "acknowledged tasks leave the queue"
    );
    // A second result of a task (a duplicate delivery's) changes nothing.
    assert!(!q.record("job1", 1, b"other").await.unwrap());
    assert_eq!(
        q.result("job1", 1).await.unwrap().as_deref(),
        Some(&b"piece"[..])
    );
    assert_eq!(q.result("job1", 7).await.unwrap(), None);
    q.destroy().await.unwrap();
}

#[tokio::test]
async fn a_task_not_acknowledged_is_delivered_again_after_ack_wait() {
    let Some(urls) = cluster() else { return };
    let q = queue(urls, "redeliver", Duration::from_secs(1), 5).await;
    q.publish(&task("job2", 0)).await.unwrap();
    // A worker takes it and dies (the delivery is dropped unacknowledged).
    let d = q.next(Duration::from_secs(2)).await.unwrap().unwrap();
    assert_eq!(d.delivered(), 1);
    drop(d);
    let t = Instant::now();
    let d = q.next(Duration::from_secs(5)).await.unwrap().unwrap();
    assert_eq!(d.task(), &task("job2", 0));
    assert_eq!(d.delivered(), 2);
    assert!(
        t.elapsed() >= Duration::from_millis(500),
        "redelivered before ack_wait"
    );
    d.ack().await.unwrap();
    assert!(q.next(Duration::from_millis(1500)).await.unwrap().is_none());
    q.destroy().await.unwrap();
}

#[tokio::test]
async fn a_failing_task_is_delivered_max_deliver_times_and_its_last_delivery_says_so() {
    let Some(urls) = cluster() else { return };
    let q = queue(urls, "maxdeliver", Duration::from_millis(500), 3).await;
    q.publish(&task("job3", 0)).await.unwrap();
    let mut deliveries = Vec::new();
    while let Some(d) = q.next(Duration::from_secs(3)).await.unwrap() {
        deliveries.push((d.delivered(), d.is_last()));
        if d.is_last() {
            q.fail("job3", "task 0 failed 3 times: a test failure")
                .await
                .unwrap();
        }
        // Never acknowledged: a worker that fails on it each time.
    }
    assert_eq!(deliveries, [(1, false), (2, false), (3, true)]);
    assert_eq!(
        q.failure("job3").await.unwrap().as_deref(),
        Some("task 0 failed 3 times: a test failure")
    );
    // The first reason stays.
    q.fail("job3", "another").await.unwrap();
    assert!(
        q.failure("job3")
            .await
            .unwrap()
            .unwrap()
            .contains("3 times")
    );
    assert_eq!(q.failure("job4").await.unwrap(), None);
    q.destroy().await.unwrap();
}

#[tokio::test]
async fn progress_keeps_a_long_task_from_being_delivered_again() {
    let Some(urls) = cluster() else { return };
    let q = queue(urls, "progress", Duration::from_secs(1), 5).await;
    q.publish(&task("job5", 0)).await.unwrap();
    let d = q.next(Duration::from_secs(2)).await.unwrap().unwrap();
    // Three ack_waits of work, reporting progress twice per ack_wait.
    for _ in 0..6 {
        tokio::time::sleep(Duration::from_millis(500)).await;
        d.progress().await.unwrap();
    }
    assert!(
        q.next(Duration::from_millis(300)).await.unwrap().is_none(),
        "a task in progress was delivered to another worker"
    );
    d.ack().await.unwrap();
    assert!(q.next(Duration::from_millis(1500)).await.unwrap().is_none());
    q.destroy().await.unwrap();
}

#[tokio::test]
async fn a_task_published_twice_is_queued_once_and_job_ids_are_checked() {
    let Some(urls) = cluster() else { return };
    let q = queue(urls, "dedupe", Duration::from_secs(30), 5).await;
    q.publish(&task("job6", 0)).await.unwrap();
    q.publish(&task("job6", 0)).await.unwrap();
    q.publish(&task("job6", 1)).await.unwrap();
    assert_eq!(q.queued().await.unwrap(), 2);
    for bad in ["", "a.b", "a b", "*", &"x".repeat(65)] {
        let e = q.publish(&task(bad, 0)).await.unwrap_err().to_string();
        assert!(e.contains("not a job id"), "{bad:?}: {e}");
        assert!(q.record(bad, 0, b"").await.is_err(), "{bad:?}");
    }
    q.destroy().await.unwrap();
}

#[tokio::test]
async fn a_watch_sees_a_jobs_results_recorded_before_and_after_it_and_its_failure() {
    let Some(urls) = cluster() else { return };
    let q = queue(urls, "watched", Duration::from_secs(30), 5).await;
    assert!(q.record("jobA", 0, b"zero").await.unwrap());
    assert!(q.record("jobB", 0, b"another job's").await.unwrap());
    let mut w = q.watch("jobA").await.unwrap();
    assert_eq!(
        w.next(Duration::from_secs(5)).await.unwrap(),
        Some(JobEvent::Done {
            index: 0,
            result: b"zero".to_vec()
        })
    );
    // Nothing else of job A yet (job B's result is not job A's).
    assert_eq!(w.next(Duration::from_millis(300)).await.unwrap(), None);
    assert!(q.record("jobA", 1, b"one").await.unwrap());
    // A duplicate's record is not seen: it did not count.
    assert!(!q.record("jobA", 1, b"again").await.unwrap());
    q.fail("jobA", "a test failure").await.unwrap();
    assert_eq!(
        w.next(Duration::from_secs(5)).await.unwrap(),
        Some(JobEvent::Done {
            index: 1,
            result: b"one".to_vec()
        })
    );
    assert_eq!(
        w.next(Duration::from_secs(5)).await.unwrap(),
        Some(JobEvent::Failed("a test failure".into()))
    );
    assert_eq!(w.next(Duration::from_millis(300)).await.unwrap(), None);
    assert!(q.watch("bad.id").await.is_err());
    q.destroy().await.unwrap();
}

#[tokio::test]
async fn a_task_handed_back_is_delivered_again_after_its_delay_not_ack_wait() {
    let Some(urls) = cluster() else { return };
    let q = queue(urls, "retried", Duration::from_secs(60), 5).await;
    q.publish(&task("job9", 0)).await.unwrap();
    let d = q.next(Duration::from_secs(5)).await.unwrap().unwrap();
    let t = Instant::now();
    d.retry(Duration::from_millis(500)).await.unwrap();
    let d = q.next(Duration::from_secs(10)).await.unwrap().unwrap();
    let waited = t.elapsed();
    assert_eq!(d.delivered(), 2);
    assert!(
        waited >= Duration::from_millis(400) && waited < Duration::from_secs(30),
        "delivered again after {waited:?}"
    );
    d.ack().await.unwrap();
    q.destroy().await.unwrap();
}
