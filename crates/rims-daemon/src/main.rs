//! `rims-daemon`: acquisition, platform control and recording on the trolley.

fn main() {
    eprintln!("rims-daemon: not built yet in this revision");
    std::process::exit(1);
}
