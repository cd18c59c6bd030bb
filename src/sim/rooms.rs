//! Occupancy-grid worlds and simulated laser scans: a floor of rooms joined by doors (with the
//! doors centred, a symmetric world; or at seeded places), an office floor of rooms on both
//! sides of a corridor, and scans ray cast on them with the beam model's noise (for the
//! range-finder models and the localisers that use them).

use nalgebra::{Vector2, Vector3};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::models::{BeamModel, Laser, OccupancyGrid, OccupancyGridError};

/// A floor of `rooms_x × rooms_y` square rooms of side `room_size` (m), walls one cell thick,
/// a 1 m door in the middle of every wall between two rooms; origin at (0, 0). Every room
/// looks like its mirror images: the symmetric world of global localisation.
pub fn rooms_world(
    rooms_x: usize,
    rooms_y: usize,
    room_size: f64,
    resolution: f64,
) -> Result<OccupancyGrid, OccupancyGridError> {
    build_rooms(rooms_x, rooms_y, room_size, resolution, |_| 0.5)
}

/// The same floor with each door at a seeded place along its wall (between 1 m from either
/// end): rooms that can be told apart.
pub fn random_rooms_world(
    rooms_x: usize,
    rooms_y: usize,
    room_size: f64,
    resolution: f64,
    seed: u64,
) -> Result<OccupancyGrid, OccupancyGridError> {
    let mut rng = <StdRng as rand::SeedableRng>::seed_from_u64(seed);
    let margin = (1.0 / room_size).min(0.45);
    let walls = 2 * (rooms_x + 1) * (rooms_y + 1);
    let places: Vec<f64> = (0..walls)
        .map(|_| rand::Rng::random_range(&mut rng, margin..1.0 - margin))
        .collect();
    build_rooms(rooms_x, rooms_y, room_size, resolution, |wall| places[wall])
}

/// An office floor: `rooms_per_side` square rooms of side `room_size` (m) on each side of a
/// corridor `corridor_width` wide that runs the floor's length, each room opening onto the
/// corridor by a 1 m door at a seeded place (at least 1 m from the room's corners); no doors
/// between rooms. Origin at (0, 0); the corridor spans `y ∈ [room_size, room_size +
/// corridor_width]`. A long corridor looks the same along its length.
pub fn office_world(
    rooms_per_side: usize,
    room_size: f64,
    corridor_width: f64,
    resolution: f64,
    seed: u64,
) -> Result<OccupancyGrid, OccupancyGridError> {
    let cells = |metres: f64| (metres / resolution).round() as usize;
    let (per_room, corridor) = (cells(room_size).max(3), cells(corridor_width).max(1));
    let width = rooms_per_side * per_room + 1;
    let height = 2 * per_room + corridor + 1;
    let mut grid = OccupancyGrid::new(width, height, resolution, Vector2::zeros())?;
    let mut rng = <StdRng as rand::SeedableRng>::seed_from_u64(seed);
    let door = cells(1.0).max(1);
    let margin = cells(1.0).min(per_room.saturating_sub(door + 1) / 2).max(1);
    // Where each room's door starts along its corridor wall (bottom row, then top row).
    let doors: Vec<usize> = (0..2 * rooms_per_side)
        .map(|_| rand::Rng::random_range(&mut rng, margin..=per_room - margin - door))
        .collect();
    let (lower, upper) = (per_room, per_room + corridor);
    for j in 0..height {
        for i in 0..width {
            let outer = i == 0 || j == 0 || i == width - 1 || j == height - 1;
            let in_rooms = j <= lower || j >= upper;
            let between_rooms = in_rooms && i % per_room == 0;
            let corridor_wall = (j == lower || j == upper) && {
                let row = usize::from(j == upper);
                let (room, within) = (i / per_room, i % per_room);
                let start = doors[(row * rooms_per_side + room).min(doors.len() - 1)];
                !(within >= start && within < start + door)
            };
            grid.set(i, j, outer || between_rooms || corridor_wall);
        }
    }
    Ok(grid)
}

/// The floor with the door of each inner wall segment at `door_at(w)` (a fraction of the
/// segment's length), `w` numbering the segments by their grid line, their place along it and
/// their orientation.
fn build_rooms(
    rooms_x: usize,
    rooms_y: usize,
    room_size: f64,
    resolution: f64,
    door_at: impl Fn(usize) -> f64,
) -> Result<OccupancyGrid, OccupancyGridError> {
    let cells = |metres: f64| (metres / resolution).round() as usize;
    let per_room = cells(room_size).max(3);
    let (width, height) = (rooms_x * per_room + 1, rooms_y * per_room + 1);
    let mut grid = OccupancyGrid::new(width, height, resolution, Vector2::zeros())?;
    let door = cells(1.0).max(1);
    // The wall segment between two corners: which room along it, which line, which way.
    let wall_index = |line: usize, segment: usize, vertical: bool| {
        2 * (line * (rooms_x.max(rooms_y) + 1) + segment) + usize::from(vertical)
    };
    let in_door = |k: usize, line: usize, vertical: bool| {
        let (segment, within) = (k / per_room, k % per_room);
        let start = (door_at(wall_index(line, segment, vertical)) * per_room as f64) as usize;
        let start = start.saturating_sub(door / 2).max(1);
        within >= start && within < start + door
    };
    for j in 0..height {
        for i in 0..width {
            let outer = i == 0 || j == 0 || i == width - 1 || j == height - 1;
            let on_x_wall = i % per_room == 0 && (outer || !in_door(j, i / per_room, true));
            let on_y_wall = j % per_room == 0 && (outer || !in_door(i, j / per_room, false));
            grid.set(i, j, on_x_wall || on_y_wall);
        }
    }
    Ok(grid)
}

/// One beam of a scan.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScanBeam {
    /// The beam's direction in the robot frame (rad).
    pub bearing: f64,
    /// The measured range (m).
    pub range: f64,
    /// The range ray casting gives on the true map (m), for learning the model.
    pub expected: f64,
}

/// A scan of `laser` from `pose`, each range drawn from `model` around the range ray casting
/// gives up to the model's `z_max`.
pub fn simulate_scan(
    grid: &OccupancyGrid,
    pose: &Vector3<f64>,
    laser: &Laser,
    model: &BeamModel,
    rng: &mut StdRng,
) -> Vec<ScanBeam> {
    (0..laser.beams)
        .map(|k| {
            let bearing = laser.bearing(k);
            let expected = grid.cast(pose, bearing, model.max_range);
            ScanBeam {
                bearing,
                range: model.sample(expected, rng),
                expected,
            }
        })
        .collect()
}
