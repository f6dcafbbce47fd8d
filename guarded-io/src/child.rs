//! Child processes that die with their parent: a QEMU or Python the harness
//! starts must not run on, reparented to PID 1, when the harness is killed.

use std::process::Command;

/// Makes `command`'s process receive `SIGKILL` when the thread that spawns
/// it exits, whatever kills this process (`kill -9` included).
///
/// The signal follows the spawning thread, not the process, so spawn from
/// a thread that outlives the child (the main thread, or the one waiting on it).
pub fn dies_with_parent(command: &mut Command) -> &mut Command {
    use std::os::unix::process::CommandExt as _;
    let parent = std::process::id();
    // SAFETY: the closure runs in the child between fork and exec and calls
    // only async-signal-safe functions (prctl, getppid, _exit).
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The parent may have died before prctl took effect.
            if libc::getppid() as u32 != parent {
                libc::_exit(1);
            }
            Ok(())
        })
    };
    command
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt as _;

    #[test]
    fn the_child_is_killed_when_its_spawning_thread_ends() {
        // The signal follows the spawning thread: a thread that spawns and
        // ends stands in for a harness that is killed.
        let mut child =
            std::thread::spawn(|| dies_with_parent(Command::new("sleep").arg("30")).spawn().unwrap()).join().unwrap();
        let started = std::time::Instant::now();
        let status = child.wait().unwrap();
        assert_eq!(status.signal(), Some(libc::SIGKILL), "{status:?}");
        assert!(started.elapsed().as_secs() < 10);
    }
}
