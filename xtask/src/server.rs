//! A bench process that serves single repetitions on command (`host-harness
//! bench act --serve`, `act_bench.py --serve`, `act_runtimes.py --serve`):
//! one command line in, one answer line out. It dies with xtask.

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

use anyhow::{bail, ensure, Context, Result};
use guarded_io::child::dies_with_parent;

/// A bench process that times one repetition per command line
/// (`host-harness bench act --serve` or `act_bench.py --serve`).
pub(crate) struct Server {
    name: String,
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl Server {
    pub(crate) fn spawn(name: &str, mut cmd: Command) -> Result<Self> {
        let mut child = dies_with_parent(&mut cmd)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start {name}"))?;
        let stdin = child.stdin.take().context("piped stdin")?;
        let stdout = BufReader::new(child.stdout.take().context("piped stdout")?);
        Ok(Server { name: name.to_string(), child, stdin, stdout })
    }

    pub(crate) fn read_line(&mut self) -> Result<String> {
        let mut line = String::new();
        if self.stdout.read_line(&mut line)? == 0 {
            bail!("{} exited before answering (its error is above)", self.name);
        }
        Ok(line.trim().to_string())
    }

    /// Sends one command line and returns the answer line.
    pub(crate) fn ask(&mut self, command: &str) -> Result<String> {
        writeln!(self.stdin, "{command}")
            .and_then(|()| self.stdin.flush())
            .with_context(|| format!("{} stopped listening", self.name))?;
        self.read_line()
    }

    /// Milliseconds of the one repetition that `command` asks for.
    pub(crate) fn time_command(&mut self, command: &str) -> Result<f64> {
        let answer = self.ask(command)?;
        answer.parse().with_context(|| format!("{} answered {answer:?} to {command:?}, not milliseconds", self.name))
    }

    /// Milliseconds of one repetition of `measure` on `preset`.
    pub(crate) fn time_ms(&mut self, preset: &str, measure: &str) -> Result<f64> {
        self.time_command(&format!("{preset} {measure}"))
    }

    pub(crate) fn quit(mut self) -> Result<()> {
        writeln!(self.stdin, "quit")?;
        drop(self.stdin);
        let status = self.child.wait()?;
        ensure!(status.success(), "{} failed ({status})", self.name);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_server_answers_and_a_dead_one_is_an_error() {
        let fake = |script: &str| {
            let mut cmd = Command::new("bash");
            cmd.args(["-c", script]);
            Server::spawn("fake", cmd).unwrap()
        };
        let mut server = fake("echo ready; while read p m; do [ \"$p\" = quit ] && exit 0; echo 2.5; done");
        assert_eq!(server.read_line().unwrap(), "ready");
        assert_eq!(server.time_ms("smoke", "infer1").unwrap(), 2.5);
        server.quit().unwrap();
        let mut server = fake("read p m; echo not-a-number");
        let err = format!("{:#}", server.time_ms("smoke", "infer1").unwrap_err());
        assert!(err.contains("not milliseconds"), "{err}");
        let err = format!("{:#}", server.time_ms("smoke", "infer1").unwrap_err());
        assert!(err.contains("exited before answering") || err.contains("stopped listening"), "{err}");
    }
}
