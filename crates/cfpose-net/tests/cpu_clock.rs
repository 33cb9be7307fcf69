//! The CPU budget clock counts this process's work and not its sleep. A test binary of its
//! own: the clock counts every thread of the process, so other tests running beside it
//! would add to its readings.

#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use cfpose_net::train::{BudgetClock, RunClock};

#[test]
fn the_cpu_clock_counts_this_process_s_work_and_not_its_sleep() {
    let clock = RunClock::start(BudgetClock::Cpu).unwrap();
    std::thread::sleep(Duration::from_millis(400));
    let slept = clock.elapsed_s();
    // Spin on this thread until the CPU clock has moved 0.3 s more: it must, and within
    // wall time the spinning took (a loaded machine only makes that wall time longer; the
    // 20 s cap only stops a clock that never moves).
    let t = Instant::now();
    let mut x = 0u64;
    while clock.elapsed_s() - slept < 0.3 && t.elapsed() < Duration::from_secs(20) {
        for _ in 0..100_000 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
        }
    }
    std::hint::black_box(x);
    let spun = clock.elapsed_s() - slept;
    let wall_s = t.elapsed().as_secs_f64();
    assert!(slept < 0.1, "400 ms asleep counted {slept} CPU s");
    assert!(spun >= 0.3, "{wall_s} s of spinning counted {spun} CPU s");
    // One spinning thread cannot use more CPU than wall time (10 ms ticks at each reading, and a few ms between them).
    assert!(
        spun <= wall_s + 0.05,
        "{wall_s} s of spinning counted {spun} CPU s"
    );
    let wall = RunClock::start(BudgetClock::Wall).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    assert!(wall.elapsed_s() >= 0.05);
    assert_eq!("cpu".parse::<BudgetClock>(), Ok(BudgetClock::Cpu));
    assert!("gpu".parse::<BudgetClock>().is_err());
}
