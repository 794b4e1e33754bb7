//! Placeholder until the distributed runtime lands: the agent process is not built yet.

fn main() -> std::process::ExitCode {
    eprintln!(
        "agent: not built yet; the control core runs in-process with `launch run --in-process`"
    );
    std::process::ExitCode::from(2)
}
