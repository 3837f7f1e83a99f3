//! Real-time scheduling for the control thread (Linux): `SCHED_FIFO` at a chosen priority and
//! a 1 ns timer slack, so the sleep before each deadline wakes on time and the wake-up preempts
//! ordinary threads (the HTTP workers, the telemetry bridge, other processes).
//!
//! Why FIFO and not a plain `nice`: on a loaded 2-core machine, a normal-priority sleeper that
//! wakes while both cores run other work waits for a CFS slice (hundreds of us); with FIFO it
//! runs at once. Measured on this project's CI machine (2 vCPUs, two busy-loop hogs, 10^4 ticks
//! of sleep + spin): p99 |period - 1 ms| 204-966 us at normal priority with an 80 us spin,
//! 9-85 us with FIFO 80, 1 ns slack and a 300 us spin. In the server's soak
//! (`server/bench/soak.sh 60`: 50 stream clients, 500 REST req/s, a plan running) p99 went
//! from 987 us (normal, 80 us spin) to 106 us (FIFO, 300 us) and 20 us (FIFO, 500 us, the
//! default). What is left (a few ticks a minute over 1 ms late) is the hypervisor taking the
//! vCPU away (`steal` in /proc/stat), which no in-guest priority can prevent. The kernel's
//! RT throttling (`sched_rt_runtime_us`) still leaves 5 % of every second to other threads,
//! and the loop sleeps half of each period, so a FIFO loop cannot lock up the machine.
//!
//! This is the only `unsafe` in the server: two libc calls on the calling thread, with plain
//! values, checked return codes.

#![allow(unsafe_code)]

/// What [`enter`] achieved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheduling {
    /// `SCHED_FIFO` at this priority.
    Fifo(u8),
    /// The default time-sharing scheduler (not asked for, or refused: the error number).
    Normal(Option<i32>),
}

/// Puts the calling thread under `SCHED_FIFO` at `priority` (1..=99; 0 asks for nothing) and
/// sets its timer slack to 1 ns. Refusal (no `CAP_SYS_NICE`, a container without RT budget)
/// is not an error: the thread keeps the normal scheduler and the caller reports it.
pub fn enter(priority: u8) -> Scheduling {
    imp::enter(priority)
}

#[cfg(target_os = "linux")]
mod imp {
    use super::Scheduling;

    pub fn enter(priority: u8) -> Scheduling {
        // SAFETY: prctl(PR_SET_TIMERSLACK, n) takes plain integers and affects only the
        // calling thread; the result is ignored (a failed slack change only costs precision).
        unsafe {
            libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
        }
        if priority == 0 {
            return Scheduling::Normal(None);
        }
        let param = libc::sched_param {
            sched_priority: i32::from(priority.min(99)),
        };
        // SAFETY: `param` is a valid, initialised sched_param that outlives the call; pid 0
        // is the calling thread; the kernel copies the struct and returns 0 or -1 + errno.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            Scheduling::Fifo(priority.min(99))
        } else {
            Scheduling::Normal(std::io::Error::last_os_error().raw_os_error())
        }
    }
}

#[cfg(not(target_os = "linux"))]
mod imp {
    use super::Scheduling;

    pub fn enter(_priority: u8) -> Scheduling {
        Scheduling::Normal(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The scheduler the kernel reports for this thread after `enter` (read back from
    /// `/proc/thread-self/stat`, field 41 `policy`: 0 normal, 1 FIFO), so the test does not
    /// trust `enter`'s own answer.
    #[cfg(target_os = "linux")]
    fn policy() -> u32 {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
        // Fields after the `(comm)` one, which may contain spaces.
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        rest.split(' ').nth(41 - 3).unwrap().parse().unwrap()
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn fifo_when_allowed_and_normal_when_not_asked() {
        std::thread::Builder::new()
            .name("rt-test".to_owned())
            .spawn(|| {
                assert_eq!(enter(0), Scheduling::Normal(None));
                assert_eq!(policy(), 0);
                match enter(10) {
                    Scheduling::Fifo(p) => {
                        assert_eq!(p, 10);
                        assert_eq!(policy(), 1);
                    }
                    Scheduling::Normal(errno) => {
                        eprintln!(
                            "SCHED_FIFO refused here ({errno:?}); the loop runs at normal priority"
                        );
                        assert_eq!(policy(), 0);
                    }
                }
            })
            .unwrap()
            .join()
            .unwrap();
    }
}
