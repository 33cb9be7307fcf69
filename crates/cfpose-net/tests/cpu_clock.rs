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
    // Spin on this thread for 400 ms of wall time: the CPU clock moves with it (less when
    // the machine is loaded and this thread waits for a core, hence the margin).
    let t = Instant::now();
    let mut x = 0u64;
    while t.elapsed() < Duration::from_millis(400) {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
    }
    std::hint::black_box(x);
    let spun = clock.elapsed_s() - slept;
    assert!(slept < 0.1, "400 ms asleep counted {slept} CPU s");
    assert!(spun > 0.1, "400 ms of spinning counted {spun} CPU s");
    let wall = RunClock::start(BudgetClock::Wall).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    assert!(wall.elapsed_s() >= 0.05);
    assert_eq!("cpu".parse::<BudgetClock>(), Ok(BudgetClock::Cpu));
    assert!("gpu".parse::<BudgetClock>().is_err());
}
