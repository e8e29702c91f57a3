use super::*;

fn exec(timeout_ms: u64, concurrency: usize) -> Exec {
    Exec::new(&Limits { request_timeout_ms: timeout_ms, concurrency, ..Limits::default() })
}

#[tokio::test]
async fn a_timed_out_job_keeps_its_core_until_it_finishes() {
    let exec = exec(20, 8);
    let cores = exec.idle_cores();
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    let slow = exec.answer(exec.blocking(Work::Decision, move || {
        let _ = rx.recv_timeout(Duration::from_secs(10));
        Ok(())
    }));
    assert!(matches!(slow.await, Err(ServiceError::Timeout { .. })));
    // the request is gone, its job is not: the core stays taken
    assert_eq!(exec.idle_cores(), cores - 1);
    tx.send(()).unwrap();
    for _ in 0..1000 {
        if exec.idle_cores() == cores {
            return;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    panic!("the finished job never gave its core back");
}

#[tokio::test]
async fn past_the_concurrency_limit_requests_are_shed_at_once() {
    let exec = exec(1000, 1);
    let slot = exec.admit().unwrap();
    assert!(matches!(exec.admit(), Err(ServiceError::Exhausted { retry_after_s: 1, .. })));
    assert!(matches!(
        exec.answer(exec.blocking(Work::Decision, || Ok(()))).await,
        Err(ServiceError::Exhausted { .. })
    ));
    drop(slot);
    assert_eq!(exec.answer(exec.blocking(Work::Decision, || Ok(7))).await.unwrap(), 7);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_waiting_on_io_lends_its_core_and_takes_one_back_only_when_free() {
    let exec = Arc::new(exec(5000, 8));
    let cores = exec.idle_cores();
    let (inside, outside) = (exec.clone(), exec.clone());
    let during = exec
        .blocking(Work::Decision, move || {
            let held = inside.idle_cores();
            let lent = cores::lend_while(|| inside.idle_cores());
            Ok((held, lent, inside.idle_cores()))
        })
        .await
        .unwrap();
    assert_eq!(during, (cores - 1, cores, cores - 1), "held, lent during the wait, taken back");
    assert_eq!(exec.idle_cores(), cores, "given back at the end");
    // every core taken while the job waits: it goes on without one, and the count stays true
    let taken: Vec<_> = (1..cores).map(|_| exec.cpu.clone().try_acquire_owned().ok()).collect();
    let (tx, rx) = std::sync::mpsc::channel::<Vec<Option<OwnedSemaphorePermit>>>();
    let inner = outside.clone();
    let (lent_tx, lent) = tokio::sync::oneshot::channel();
    let job = tokio::spawn(async move {
        outside
            .blocking(Work::Decision, move || {
                let after = cores::lend_while(|| {
                    let _ = lent_tx.send(());
                    rx.recv().unwrap()
                });
                Ok((after, inner.idle_cores()))
            })
            .await
    });
    lent.await.unwrap();
    // the first `cores - 1` permits, then the one the waiting job lent
    let mut taken = taken;
    taken.push(exec.cpu.clone().try_acquire_owned().ok());
    assert!(taken.iter().all(Option::is_some), "all {cores} cores were free to take");
    tx.send(taken).unwrap();
    let (taken, free_after) = job.await.unwrap().unwrap();
    assert_eq!(free_after, 0, "no core was free, and none was made up");
    drop(taken);
    assert_eq!(exec.idle_cores(), cores, "the count is whole again");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn spare_work_holds_no_core_and_stops_when_a_job_has_to_wait_for_one() {
    let exec = Arc::new(exec(10_000, 8));
    let cores = exec.idle_cores();
    let (started, running) = std::sync::mpsc::channel();
    // spare work that runs until it is told to stop (or 20 s: a failure)
    let spin = move || {
        let _ = started.send(());
        let began = std::time::Instant::now();
        while !cancel::requested() && began.elapsed() < Duration::from_secs(20) {
            std::hint::spin_loop();
        }
        cancel::requested()
    };
    let spare = tokio::spawn({
        let exec = exec.clone();
        async move { exec.spare(spin).await }
    });
    running.recv().unwrap();
    assert_eq!(exec.idle_cores(), cores, "spare work takes no core from the pool");
    // every core taken: a decision has to wait, and the spare work stops for it
    let taken: Vec<_> = (0..cores).map(|_| exec.cpu.clone().try_acquire_owned().unwrap()).collect();
    let exec2 = exec.clone();
    let decided = tokio::spawn(async move { exec2.blocking(Work::Decision, || Ok(7)).await });
    assert!(spare.await.unwrap().unwrap().unwrap(), "stopped by the queued decision, not by its 20 s");
    // while a job is queued, spare work does not start
    assert!(!exec.can_spare() && exec.spare(|| ()).await.is_none());
    drop(taken);
    assert_eq!(decided.await.unwrap().unwrap(), 7);
    assert_eq!(exec.spare(|| 5).await.unwrap().unwrap(), 5);
    assert_eq!(exec.idle_cores(), cores);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn spare_work_waits_at_its_checkpoints_while_requests_fill_the_cores() {
    let exec = Arc::new(exec(10_000, 64));
    assert_eq!((requests_room(1), requests_room(2), requests_room(16)), (1, 1, 8));
    let slots: Vec<_> = (0..requests_room(cores::count())).map(|_| exec.admit().unwrap()).collect();
    let passed = Arc::new(AtomicUsize::new(0));
    let spare = tokio::spawn({
        let (exec, passed) = (exec.clone(), passed.clone());
        async move {
            exec.spare(move || {
                while passed.load(Ordering::Relaxed) < 100 && !cores::checkpoint() {
                    passed.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await
        }
    });
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(passed.load(Ordering::Relaxed), 0, "it waits at its first checkpoint while the requests run");
    drop(slots);
    spare.await.unwrap().unwrap().unwrap();
    assert_eq!(passed.load(Ordering::Relaxed), 100, "it went on once they were answered");
}
