fn main() {
    println!("pathlog");
}
