fn main() -> std::process::ExitCode {
    match carina::cli::run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("carina: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
