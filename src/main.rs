fn main() {
    println!("brushflow {}", env!("CARGO_PKG_VERSION"));
}
