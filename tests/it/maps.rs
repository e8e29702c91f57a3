use std::path::Path;

use mrta_core::map::{Cell, Components, Grid, MapKind, MapLimits, generate, parse_map, to_movingai};

use crate::helpers::{bench_maps, maps_dir};

fn parse(text: &str) -> Result<Grid, String> {
    parse_map(text, Path::new("x.map"), MapLimits::default()).map_err(|e| e.to_string())
}

#[test]
fn parses_all_cell_kinds_with_crlf_and_trailing_blank_lines() {
    let g = parse("type octile\r\nheight 2\r\nwidth 4\r\nmap\r\n.GS@\r\nOTW.\r\n\r\n\n").unwrap();
    assert_eq!((g.width(), g.height()), (4, 2));
    let free: Vec<bool> = (0..8).map(|i| g.is_free_index(i)).collect();
    assert_eq!(free, [true, true, true, false, false, false, false, true]);
}

#[test]
fn malformed_files_name_line_and_column() {
    let cases = [
        ("", "x.map:1:1: expected `type`, found an empty line"),
        ("type octile\nheigth 2\nwidth 2\nmap\n..\n..\n", "x.map:2:1: expected `height`, found `heigth`"),
        (
            "type grid\nheight 2\nwidth 2\nmap\n..\n..\n",
            "x.map:1:6: map type must be `octile`, found \"grid\"",
        ),
        (
            "type octile\nheight two\nwidth 2\nmap\n..\n..\n",
            "x.map:2:8: `height` must be a positive integer, found `two`",
        ),
        ("type octile\nheight 2\nwidth 3\nmap\n...\n..\n", "x.map:6:3: row has 2 cells, expected 3"),
        ("type octile\nheight 2\nwidth 3\nmap\n....\n...\n", "x.map:5:4: row is longer than the width 3"),
        (
            "type octile\nheight 2\nwidth 3\nmap\n...\n.?.\n",
            "x.map:6:2: unknown cell character '?' (passable: . G S; blocked: @ O T W)",
        ),
        ("type octile\nheight 3\nwidth 3\nmap\n...\n...\n", "x.map:7:1: expected 3 map rows, found 2"),
        ("type octile\nheight 1\nwidth 1\nmap\n.\n@\n", "x.map:6:1: unexpected text after the 1 map rows"),
        ("type octile\nheight 1\nwidth 1\n", "x.map:4:1: expected `map`, found an empty line"),
        ("type octile\nheight 1\nwidth 1", "x.map:4:1: missing header line `map`"),
    ];
    for (text, want) in cases {
        assert_eq!(parse(text).unwrap_err(), want, "for {text:?}");
    }
}

#[test]
fn size_over_the_limit_is_refused_before_reading_rows() {
    let limits = MapLimits { max_width: 64, max_height: 64 };
    let err = parse_map("type octile\nheight 10\nwidth 65\nmap\n", Path::new("big.map"), limits).unwrap_err();
    assert_eq!(err.to_string(), "big.map:3:7: width 65 is over the limit of 64");
}

#[test]
fn missing_file_is_an_error_naming_it() {
    let err = mrta_core::map::read_map(Path::new("/nonexistent/nope.map")).unwrap_err();
    assert!(err.to_string().starts_with("/nonexistent/nope.map: cannot read"), "{err}");
}

#[test]
fn writer_round_trips() {
    let g = generate(&MapKind::Random { density: 0.3 }, 37, 23, 5);
    assert_eq!(parse(&to_movingai(&g)).unwrap(), g);
}

#[test]
fn real_benchmark_maps_parse() {
    let Some(dir) = bench_maps() else { return };
    for name in ["maze-128-128-10.map", "den520d.map", "Berlin_1_256.map", "lak202d.map"] {
        let g = mrta_core::map::read_map(&dir.join(name)).unwrap();
        assert!(g.free_count() > 0, "{name}");
    }
}

#[test]
fn fit_is_nearest_neighbour() {
    let g = Grid::from_fn(4, 2, |c| c.x % 2 == 0);
    // upsampling doubles each column
    let up = g.fit(8, 2);
    let row: Vec<bool> = (0..8).map(|x| up.is_free(Cell::new(x, 0))).collect();
    assert_eq!(row, [true, true, false, false, true, true, false, false]);
    // downsampling takes the cell under each target centre
    let down = g.fit(2, 1);
    assert_eq!((down.is_free(Cell::new(0, 0)), down.is_free(Cell::new(1, 0))), (false, false));
    assert_eq!(g.fit(4, 2), g);
}

#[test]
fn fitting_the_benchmark_maze_keeps_it_one_component() {
    let Some(dir) = bench_maps() else { return };
    let g = mrta_core::map::read_map(&dir.join("maze-128-128-10.map")).unwrap().fit(100, 100);
    assert_eq!((g.width(), g.height()), (100, 100));
    let comps = Components::of(&g);
    let largest = comps.sizes()[comps.largest().unwrap() as usize];
    assert!(largest as f64 > 0.95 * g.free_count() as f64);
}

#[test]
fn largest_component_is_found() {
    // a 3-cell and a 1-cell component
    let g = parse("type octile\nheight 2\nwidth 4\nmap\n..@.\n.@@@\n").unwrap();
    let comps = Components::of(&g);
    assert_eq!(comps.count(), 2);
    assert_eq!(comps.largest_cells(&g), vec![Cell::new(0, 0), Cell::new(1, 0), Cell::new(0, 1)]);
    // diagonal contact does not join components (no corner cutting)
    let d = parse("type octile\nheight 2\nwidth 2\nmap\n.@\n@.\n").unwrap();
    assert_eq!(Components::of(&d).count(), 2);
}

fn kinds() -> Vec<MapKind> {
    vec![
        MapKind::Maze { corridor: 4 },
        MapKind::Rooms { room: 8, door: 2, extra_doors: 0.3 },
        MapKind::Random { density: 0.25 },
        MapKind::City { block: 10, street: 2 },
        MapKind::Warehouse { shelf: 8, aisle: 2 },
    ]
}

#[test]
fn generators_are_deterministic_and_seed_sensitive() {
    for kind in kinds() {
        let a = generate(&kind, 60, 50, 3);
        assert_eq!(a, generate(&kind, 60, 50, 3), "{kind:?}");
        assert_ne!(a, generate(&kind, 60, 50, 4), "{kind:?}");
        assert_eq!((a.width(), a.height()), (60, 50));
        assert!(a.free_count() > 60 * 50 / 3, "{kind:?} leaves too little free space");
    }
}

#[test]
fn structured_generators_connect_every_free_cell() {
    for kind in kinds().into_iter().filter(|k| !matches!(k, MapKind::Random { .. })) {
        for seed in 0..5 {
            let g = generate(&kind, 64, 64, seed);
            assert_eq!(Components::of(&g).count(), 1, "{kind:?} seed {seed}");
        }
    }
}

#[test]
fn maze_has_walls_of_one_cell_and_corridors_of_the_given_width() {
    let g = generate(&MapKind::Maze { corridor: 5 }, 25, 25, 1);
    // the border is wall, the first cell interior is a corridor cell
    assert!(!g.is_free(Cell::new(0, 0)) && g.is_free(Cell::new(1, 1)) && g.is_free(Cell::new(5, 5)));
    // lattice posts at multiples of corridor + 1 are always walls
    assert!(!g.is_free(Cell::new(6, 6)) && !g.is_free(Cell::new(12, 18)));
}

#[test]
fn parameters_are_validated() {
    assert!(MapKind::Maze { corridor: 0 }.validate(100, 100).unwrap_err().contains("corridor"));
    assert!(MapKind::Random { density: 1.5 }.validate(100, 100).unwrap_err().contains("density"));
    assert!(
        MapKind::Rooms { room: 8, door: 9, extra_doors: 0.1 }
            .validate(100, 100)
            .unwrap_err()
            .contains("door")
    );
    assert!(MapKind::Maze { corridor: 10 }.validate(100, 100).is_ok());
}

#[test]
fn shipped_maps_are_what_the_generators_make() {
    let out = tempfile::tempdir().unwrap();
    let status = std::process::Command::new("bash")
        .arg(maps_dir().join("generate.sh"))
        .arg(out.path())
        .env("MRTA", env!("CARGO_BIN_EXE_mrta"))
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let mut count = 0;
    for entry in std::fs::read_dir(out.path()).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap();
        let shipped = std::fs::read(maps_dir().join(name)).unwrap_or_default();
        assert_eq!(
            std::fs::read(&path).unwrap(),
            shipped,
            "maps/{} differs from its generator",
            name.to_string_lossy()
        );
        count += 1;
    }
    assert_eq!(count, 5, "one map of each kind");
}
