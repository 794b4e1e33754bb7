//! `launch top` in a pseudo-terminal: it follows a run and exits on `q` and at the run's end.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::support::*;

/// A tmux server of its own (a pseudo-terminal for a full-screen program), killed on drop.
struct Tmux(String);

impl Tmux {
    fn new(tag: &str) -> Self {
        Self(format!("sc-{tag}-{}", std::process::id()))
    }

    fn run(&self, args: &[&str]) -> std::process::Output {
        Command::new("tmux")
            .args(["-L", &self.0])
            .args(args)
            .output()
            .expect("tmux (scripts/setup.sh --test installs it)")
    }

    /// The screen's text.
    fn screen(&self) -> String {
        String::from_utf8_lossy(&self.run(&["capture-pane", "-p"]).stdout).into_owned()
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.run(&["kill-server"]);
    }
}

/// The steps done that a frame of `launch top` shows (`step 12 / 400`).
fn steps_shown(frame: &str) -> Option<u64> {
    let at = frame.find("| step ")? + "| step ".len();
    frame[at..].split(' ').next()?.parse().ok()
}

/// The robots a frame of `launch top` lists: rows whose first field is a robot number.
fn robots_shown(frame: &str) -> Vec<u64> {
    frame
        .lines()
        .skip_while(|l| !l.starts_with("robot"))
        .skip(1)
        .map_while(|l| l.split_whitespace().next()?.parse().ok())
        .collect()
}

/// Waits until `cond` holds for tmux's screen; returns that screen.
fn wait_screen(t: &Tmux, what: &str, cond: impl Fn(&str) -> bool) -> String {
    let t0 = Instant::now();
    loop {
        let screen = t.screen();
        if cond(&screen) {
            return screen;
        }
        assert!(
            t0.elapsed() < FAILSAFE,
            "the view never showed {what}:\n{screen}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_live_view_follows_a_run_and_exits_on_q_and_at_the_run_s_end() {
    let mut g = Guard::new("top");
    let dir = g.out("run");
    let prefix = format!("{}run_", g.prefix);
    // A text view started before its run waits for it and stays to the end.
    let text_view = Command::new(bin("launch"))
        .args(["top", "--prefix", &prefix, "--batch", "--refresh-ms", "100"])
        .args(["--wait-s", "600"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    g.children.push(text_view);
    let text_view = g.children.len() - 1;
    let script = g.out("bias.toml");
    std::fs::write(
        &script,
        "[[event]]\nkind = \"sensor_bias\"\nrobot = 2\nfrom = 0\nbias = [0.5, 0.0]\n",
    )
    .unwrap();
    let script = script.display().to_string();
    let run = g.launch(
        "run",
        &[
            "--realtime",
            "--set",
            "run.duration_s=600",
            "--set",
            SLOW_OK,
            "--attack",
            &script,
        ],
    );
    // The full-screen view in a pseudo-terminal, attached by the run's directory.
    let tmux = Tmux::new("top");
    let rc = g.out("top.rc");
    let view = format!(
        "{} top {} --wait-s 600; echo $? > {}; sleep 600",
        bin("launch").display(),
        dir.display(),
        rc.display()
    );
    let started = tmux.run(&["new-session", "-d", "-x", "120", "-y", "24", &view]);
    assert!(
        started.status.success(),
        "{}",
        String::from_utf8_lossy(&started.stderr)
    );
    let first = wait_screen(&tmux, "the four robots", |s| {
        robots_shown(s) == [1, 2, 3, 4] && steps_shown(s).is_some_and(|u| u > 0)
    });
    assert!(first.contains("snapshots checked"), "{first}");
    assert!(
        first.contains("attacks active: sensor_bias on 2"),
        "{first}"
    );
    let u = steps_shown(&first).unwrap();
    wait_screen(&tmux, "the step advancing", |s| {
        steps_shown(s).is_some_and(|v| v > u)
    });
    let sent = tmux.run(&["send-keys", "q"]);
    assert!(sent.status.success());
    let t0 = Instant::now();
    let code = loop {
        if let Some(c) = std::fs::read_to_string(&rc)
            .ok()
            .filter(|c| c.ends_with('\n'))
        {
            break c;
        }
        assert!(t0.elapsed() < FAILSAFE, "q did not end the view");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(code.trim(), "0", "q ends the view with exit code 0");
    // The run goes on without the view; Ctrl-C ends it, and the text view with it.
    wait_rows(&dir, 4 * (u as usize + 2));
    signal(g.children[run].id(), 2);
    let (status, err) = g.wait(run);
    assert_eq!(status.code(), Some(130), "{err}");
    let (status, err) = g.wait(text_view);
    let mut out = String::new();
    g.children[text_view]
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    assert!(status.success(), "{err}");
    let frames: Vec<&str> = out
        .split("launch top: ")
        .filter(|f| !f.trim().is_empty())
        .collect();
    let last = frames.last().expect("no frame");
    assert!(last.contains("| run ended"), "{last}");
    assert_eq!(robots_shown(last), [1, 2, 3, 4], "{last}");
    assert_eq!(
        steps_shown(last),
        summary(&dir)["run"]["steps_completed"].as_u64(),
        "{last}"
    );
    let shown: Vec<u64> = frames.iter().filter_map(|f| steps_shown(f)).collect();
    assert!(
        shown.windows(2).all(|w| w[0] <= w[1]) && shown.len() >= 2,
        "{shown:?}"
    );
    assert!(
        wire::leftovers(&prefix).is_empty(),
        "{:?}",
        wire::leftovers(&prefix)
    );
}
