// Refuses single allocations above a parser's cap while it reads an untrusted file (see carina_core::allocation_cap).
#[global_allocator]
static ALLOCATOR: carina_core::allocation_cap::CappedAllocator =
    carina_core::allocation_cap::CappedAllocator;

fn main() -> std::process::ExitCode {
    match carina::cli::run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("carina: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
