"""Tests scripts/import-cycles on a small fixture workspace (stdlib unittest; pytest runs it too).

python3 -m unittest scripts/test_import_cycles.py
"""

import os
import subprocess
import sys
import tempfile
import textwrap
import unittest

CHECKER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "import-cycles")

# A 3-file circle a -> b -> c -> a (a `use`, a path in code, a `super::` use); a circle
# d <-> e and d <-> only_test.rs that exists only in test code; a path into an inline module;
# a mod.rs facade with its child; a #[path] module; paths in strings and comments; a glob
# shim, and a glob re-export in the crate root's prelude.
FIXTURE = {
    "Cargo.toml": '[workspace]\nmembers = ["fix"]\n',
    "fix/Cargo.toml": '[package]\nname = "fix"\nversion = "0.1.0"\n',
    "fix/src/lib.rs": """\
        pub mod a;
        pub mod b;
        pub mod c;
        mod d;
        mod e;
        mod m;
        pub mod shim;
        #[cfg(test)]
        mod only_test;
        #[cfg(all(test, feature = "x"))]
        mod also_test;

        pub mod prelude {
            pub use crate::a::*;
        }
        """,
    "fix/src/a.rs": """\
        use crate::b::B;
        pub struct A(pub B);
        """,
    "fix/src/b.rs": """\
        pub struct B;
        pub fn make() -> crate::c::C {
            crate::c::C
        }
        """,
    "fix/src/c.rs": """\
        use super::a::A;
        // use crate::d::D; is a comment
        pub struct C;
        pub const S: &str = "crate::d::D in a string";
        pub const R: &str = r#"use crate::e::inner"#;
        pub fn f(_: A) -> char { '"' }
        """,
    "fix/src/d.rs": """\
        use crate::e::inner::helper;
        use crate::b::*;
        pub struct D;
        pub fn g() -> B { helper(); B }
        #[cfg(test)]
        use crate::only_test::T;
        """,
    "fix/src/e.rs": """\
        pub mod inner {
            pub fn helper() {}
        }
        #[cfg(test)]
        mod tests {
            use crate::d::D;
        }
        """,
    "fix/src/only_test.rs": """\
        pub struct T(pub crate::d::D);
        """,
    "fix/src/also_test.rs": """\
        use crate::d::D;
        """,
    "fix/src/m/mod.rs": """\
        mod x;
        #[path = "y_impl.rs"]
        mod y;
        pub use x::X;
        pub struct T;
        pub fn run() { y::go() }
        """,
    "fix/src/m/x.rs": """\
        use super::T;
        pub struct X(pub T);
        """,
    "fix/src/m/y_impl.rs": """\
        pub fn go() { let _ = super::T; }
        """,
    "fix/src/shim.rs": """\
        pub use crate::b::*;
        """,
    # Integration tests and examples are never part of the crate's module graph.
    "fix/tests/it.rs": "use fix::a::A;\n",
}

EXPECTED = """\
fix: import circle: a.rs -> b.rs -> c.rs -> a.rs
      a.rs:1: use crate::b::B
      b.rs:2: crate::c::C
      c.rs:1: use super::a::A
fix: allowed (crate prelude): lib.rs:14: pub use crate::a::*;
fix: glob re-export shim: shim.rs:1: pub use crate::b::*;
import-cycles: 1 import circle(s), 1 glob re-export shim(s)
"""


def write_tree(root, files):
    for rel, text in files.items():
        path = os.path.join(root, rel)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w", encoding="utf-8") as f:
            f.write(textwrap.dedent(text))


def run(root):
    return subprocess.run([sys.executable, CHECKER, root], capture_output=True, text=True)


class ImportCycles(unittest.TestCase):
    def test_reports_the_circle_and_the_shim_only(self):
        with tempfile.TemporaryDirectory() as root:
            write_tree(root, FIXTURE)
            r = run(root)
        self.assertEqual(r.stdout, EXPECTED)
        self.assertEqual(r.returncode, 1)

    def test_clean_tree_passes(self):
        files = dict(FIXTURE)
        files["fix/src/c.rs"] = "pub struct C;\n"
        files["fix/src/shim.rs"] = "pub use crate::b::B;\n"
        with tempfile.TemporaryDirectory() as root:
            write_tree(root, files)
            r = run(root)
        self.assertEqual(r.stdout, "fix: allowed (crate prelude): lib.rs:14: pub use crate::a::*;\n"
                         "import-cycles: no import circles, no glob re-export shims\n")
        self.assertEqual(r.returncode, 0)

    def test_test_only_code_counts_once_compiled_always(self):
        # Without #[cfg(test)] the e.rs tests module closes d -> e -> d.
        files = dict(FIXTURE)
        files["fix/src/e.rs"] = FIXTURE["fix/src/e.rs"].replace("#[cfg(test)]", "")
        with tempfile.TemporaryDirectory() as root:
            write_tree(root, files)
            r = run(root)
        self.assertIn("fix: import circle: d.rs -> e.rs -> d.rs\n", r.stdout)
        self.assertIn("      d.rs:1: use crate::e::inner::helper\n", r.stdout)
        self.assertEqual(r.returncode, 1)

    def test_a_name_a_facade_re_exports_leads_to_its_file(self):
        # d.rs names m::X, which m/mod.rs re-exports from m/x.rs; m/x.rs uses d.rs.
        files = dict(FIXTURE)
        files["fix/src/d.rs"] = FIXTURE["fix/src/d.rs"] + "pub fn h(_: crate::m::X) {}\n"
        files["fix/src/m/x.rs"] = FIXTURE["fix/src/m/x.rs"] + "use crate::d::D;\n"
        with tempfile.TemporaryDirectory() as root:
            write_tree(root, files)
            r = run(root)
        self.assertIn("fix: import circle: d.rs -> m/x.rs -> d.rs\n"
                      "      d.rs:7: crate::m::X\n"
                      "      m/x.rs:3: use crate::d::D\n", r.stdout)


if __name__ == "__main__":
    unittest.main()
