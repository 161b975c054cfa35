//! Shared test fixtures: known-answer vectors and the keys they define.
//!
//! The vectors (and so the fixture keys) come from `vectors/gen_vectors.py`,
//! an independent implementation; no test generates primes.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crypt3d_core::{
    MasterSecret, Params, ServerKey, UserKey,
    crypto_bigint::{Uint, Word},
};

/// One `[section]` of a vector file: its key/value pairs in order.
pub struct Section {
    pub name: String,
    pub entries: Vec<(String, String)>,
}

impl Section {
    pub fn get(&self, key: &str) -> &str {
        &self
            .entries
            .iter()
            .find(|(k, _)| k == key)
            .unwrap_or_else(|| panic!("missing {key} in [{}]", self.name))
            .1
    }

    pub fn uint<const N: usize>(&self, key: &str) -> Uint<N> {
        parse_hex(self.get(key))
    }

    pub fn num(&self, key: &str) -> u64 {
        self.get(key).parse().unwrap()
    }
}

/// Big-endian hex of exactly `16·N` digits.
pub fn parse_hex<const N: usize>(s: &str) -> Uint<N> {
    assert_eq!(s.len(), N * 16, "hex width");
    let mut words = [0 as Word; N];
    for (i, w) in words.iter_mut().enumerate() {
        let start = s.len() - (i + 1) * 16;
        *w = Word::from_str_radix(&s[start..start + 16], 16).unwrap();
    }
    Uint::from_words(words)
}

pub fn parse(text: &str) -> Vec<Section> {
    let mut out: Vec<Section> = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            out.push(Section {
                name: name.into(),
                entries: Vec::new(),
            });
        } else {
            let (k, v) = line.split_once(" = ").expect("key = value");
            out.last_mut()
                .expect("section first")
                .entries
                .push((k.into(), v.into()));
        }
    }
    out
}

pub fn sections<'a>(all: &'a [Section], name: &str) -> Vec<&'a Section> {
    all.iter().filter(|s| s.name == name).collect()
}

pub const N1024: &str = include_str!("../vectors/n1024.txt");
pub const N2048: &str = include_str!("../vectors/n2048.txt");

/// Params, master secret and two users' keys from a vector file.
pub struct Fixture<const H: usize, const L: usize, const W: usize> {
    pub params: Params<H, L>,
    pub master: MasterSecret<L>,
    pub user_a: UserKey<W>,
    pub server_a: ServerKey<W>,
    pub user_b: UserKey<W>,
    pub server_b: ServerKey<W>,
    /// The vector's factors of `n`.
    pub trapdoor: crypt3d_core::Trapdoor<H>,
    pub sections: Vec<Section>,
}

impl<const H: usize, const L: usize, const W: usize> Fixture<H, L, W> {
    pub fn load(text: &str) -> Self {
        let sections = parse(text);
        let p = &sections[0];
        assert_eq!(p.name, "params");
        let params = Params::<H, L>::from_parts(p.uint("n"), p.uint("g")).unwrap();
        let full = crypt3d_core::Profile::Full;
        let master = MasterSecret::from_uint(&params, p.uint("x"), full).unwrap();
        let key = |u: &str| {
            (
                UserKey::from_uint(&params, p.uint(&format!("x1_{u}")), full).unwrap(),
                ServerKey::from_parts(
                    &params,
                    p.uint(&format!("x2_{u}_mag")),
                    p.num(&format!("x2_{u}_neg")) == 1,
                    full,
                )
                .unwrap(),
            )
        };
        let (user_a, server_a) = key("a");
        let (user_b, server_b) = key("b");
        let trapdoor = crypt3d_core::Trapdoor::new(&params, &p.uint("p"), &p.uint("q")).unwrap();
        Self {
            params,
            master,
            user_a,
            server_a,
            user_b,
            server_b,
            trapdoor,
            sections,
        }
    }
}

pub type Fixture1024 = Fixture<16, 32, 34>;
pub type Fixture2048 = Fixture<32, 64, 66>;

pub fn fixture1024() -> &'static Fixture1024 {
    static F: std::sync::OnceLock<Fixture1024> = std::sync::OnceLock::new();
    F.get_or_init(|| Fixture::load(N1024))
}

pub fn fixture2048() -> &'static Fixture2048 {
    static F: std::sync::OnceLock<Fixture2048> = std::sync::OnceLock::new();
    F.get_or_init(|| Fixture::load(N2048))
}
