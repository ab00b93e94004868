//! The built-in tasks: name, instruction, stages, initial-state choices and success predicate.
//!
//! Every task shares the scene; only the instruction tells the policy which one it is doing,
//! as in LIBERO. The order of [`TASKS`] is part of the benchmark (scan records index by it).

use super::geom::*;
use super::scene::*;

/// One built-in task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Task {
    PressRed,
    OpenDrawer,
    CloseDrawer,
    PushGreen,
    PlaceRed,
    PressRedThenBlue,
    StackGreenOnRed,
    BlueInDrawer,
}

/// All tasks, in suite order.
pub const TASKS: [Task; 8] = [
    Task::PressRed,
    Task::OpenDrawer,
    Task::CloseDrawer,
    Task::PushGreen,
    Task::PlaceRed,
    Task::PressRedThenBlue,
    Task::StackGreenOnRed,
    Task::BlueInDrawer,
];

/// The drawer counts as open from this opening on.
pub const OPEN_AT: f32 = 0.85;
/// The drawer counts as closed up to this opening.
pub const CLOSED_AT: f32 = 0.05;

impl Task {
    /// Short, stable name used in scan records.
    pub fn name(self) -> &'static str {
        match self {
            Task::PressRed => "press-red",
            Task::OpenDrawer => "open-drawer",
            Task::CloseDrawer => "close-drawer",
            Task::PushGreen => "push-green",
            Task::PlaceRed => "place-red",
            Task::PressRedThenBlue => "press-red-blue",
            Task::StackGreenOnRed => "stack-green-red",
            Task::BlueInDrawer => "drawer-blue",
        }
    }

    /// The natural-language instruction the policy is conditioned on.
    pub fn instruction(self) -> &'static str {
        match self {
            Task::PressRed => "press the red button",
            Task::OpenDrawer => "open the drawer",
            Task::CloseDrawer => "close the drawer",
            Task::PushGreen => "push the green block into the goal zone",
            Task::PlaceRed => "put the red block in the goal zone",
            Task::PressRedThenBlue => "press the red button, then the blue button",
            Task::StackGreenOnRed => "stack the green block on the red block",
            Task::BlueInDrawer => "open the drawer and put the blue block in it",
        }
    }

    /// The stages an expert goes through, for documentation and the CLI.
    pub fn stages(self) -> &'static [&'static str] {
        match self {
            Task::PressRed => &["reach the red button", "hold it pressed"],
            Task::OpenDrawer => &["grasp the handle", "pull the drawer open"],
            Task::CloseDrawer => &["grasp the handle", "push the drawer shut"],
            Task::PushGreen => &["get behind the green block", "push it into the zone"],
            Task::PlaceRed => &["grasp the red block", "carry it to the zone", "release"],
            Task::PressRedThenBlue => &["press the red button", "press and hold the blue button"],
            Task::StackGreenOnRed => &[
                "grasp the green block",
                "centre it over the red block",
                "release",
            ],
            Task::BlueInDrawer => &[
                "grasp the handle",
                "pull the drawer open",
                "grasp the blue block",
                "drop it in the drawer",
            ],
        }
    }

    /// Per-task initial-state choices: only closing the drawer starts with it open.
    pub fn init(self) -> InitSpec {
        match self {
            Task::CloseDrawer => InitSpec {
                opening: (0.5, 1.0),
            },
            _ => InitSpec {
                opening: (0.0, 0.0),
            },
        }
    }

    /// The success predicate; the episode succeeds once it held `success_hold` steps in a row.
    pub fn success(self, s: &Scene, ph: &Physics) -> bool {
        let pressing = |b: usize| {
            s.closed
                && s.held == Held::Nothing
                && s.moved <= ph.steady
                && dist(s.ee, s.buttons[b]) < ph.button_radius
        };
        match self {
            Task::PressRed => pressing(RED_BUTTON),
            // The handle must be let go: a drawer still in hand is not yet opened or closed.
            Task::OpenDrawer => s.opening >= OPEN_AT && s.held != Held::Handle,
            Task::CloseDrawer => s.opening <= CLOSED_AT && s.held != Held::Handle,
            Task::PushGreen => s.on_table(GREEN) && dist(s.blocks[GREEN], s.zone) < ZONE_RADIUS,
            Task::PlaceRed => {
                s.held != Held::Block(RED as u8)
                    && !s.in_drawer[RED]
                    && dist(s.blocks[RED], s.zone) < ZONE_RADIUS
            }
            Task::PressRedThenBlue => {
                s.first_lit == Some(RED_BUTTON as u8) && pressing(BLUE_BUTTON)
            }
            Task::StackGreenOnRed => s.on[GREEN] == Some(RED as u8),
            Task::BlueInDrawer => s.in_drawer[BLUE] && s.held != Held::Block(BLUE as u8),
        }
    }

    /// The success predicate in words (documentation and the CLI).
    pub fn success_text(self) -> &'static str {
        match self {
            Task::PressRed => "steady, closed, empty gripper within button_radius of the red button",
            Task::OpenDrawer => "drawer opening >= 0.85 and the handle released",
            Task::CloseDrawer => "drawer opening <= 0.05 and the handle released",
            Task::PushGreen => "green block on the table, centre within 0.07 of the zone centre",
            Task::PlaceRed => {
                "red block not held, not in the drawer, centre within 0.07 of the zone centre"
            }
            Task::PressRedThenBlue => {
                "red button lit first, and a steady, closed, empty gripper within button_radius of the blue button"
            }
            Task::StackGreenOnRed => {
                "green block resting on the red block (released by a steady hand within stack_tolerance of its centre)"
            }
            Task::BlueInDrawer => "blue block in the drawer and not held",
        }
    }
}
