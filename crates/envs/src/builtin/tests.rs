//! Unit tests of the scene physics, predicates, observation layout and experts, on hand-built
//! scenes whose outcomes follow from the geometry by hand.

use super::expert;
use super::geom::*;
use super::obs;
use super::scene::*;
use super::task::*;

const PH: Physics = Physics {
    max_step: 0.01,
    button_radius: 0.02,
    stack_tolerance: 0.008,
    steady: 0.005,
};
const EPS: f32 = 1e-5;

/// Blocks on a row at y = 0.2, buttons at y = 0.5, the zone between, drawer closed at x = 0.5.
fn base() -> Scene {
    Scene {
        ee: [0.5, 0.35],
        closed: false,
        held: Held::Nothing,
        blocks: [[0.2, 0.2], [0.5, 0.2], [0.8, 0.2]],
        on: [None; NUM_BLOCKS],
        in_drawer: [false; NUM_BLOCKS],
        drawer_x: 0.5,
        opening: 0.0,
        buttons: [[0.2, 0.5], [0.8, 0.5]],
        lit: [false; NUM_BUTTONS],
        first_lit: None,
        zone: [0.5, 0.45],
        moved: 0.0,
    }
}

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() < EPS
}

#[test]
fn open_gripper_passes_over_blocks() {
    let mut s = base();
    s.ee = [0.4, 0.2];
    for _ in 0..20 {
        s.step([1.0, 0.0, -1.0], &PH);
    }
    assert!(close(s.ee[0], 0.6));
    assert_eq!(s.blocks, base().blocks);
}

#[test]
fn closed_gripper_shoves_block_to_contact_distance() {
    let mut s = base();
    s.ee = [0.4, 0.2];
    s.closed = true;
    for _ in 0..10 {
        s.step([1.0, 0.0, 1.0], &PH);
    }
    // Effector at 0.5 after 10 steps of 0.01; the green block is kept at contact ahead of it.
    assert!(close(s.ee[0], 0.5));
    assert!(
        close(s.blocks[GREEN][0], 0.5 + PUSH_DIST),
        "{:?}",
        s.blocks[GREEN]
    );
    assert!(close(s.blocks[GREEN][1], 0.2));
    assert_eq!(
        s.held,
        Held::Nothing,
        "closing never happened, so nothing was grasped"
    );
}

#[test]
fn action_components_beyond_one_are_clamped() {
    let mut s = base();
    s.step([7.0, -3.0, 0.0], &PH);
    assert!(close(s.ee[0], 0.51) && close(s.ee[1], 0.34), "{:?}", s.ee);
}

#[test]
fn closing_within_reach_grasps_the_block_and_it_moves_with_the_hand() {
    let mut s = base();
    s.ee = [0.51, 0.2];
    s.step([0.0, 0.0, 1.0], &PH);
    assert_eq!(s.held, Held::Block(GREEN as u8));
    assert_eq!(s.blocks[GREEN], s.ee);
    s.step([0.0, 1.0, 1.0], &PH);
    assert!(close(s.blocks[GREEN][1], 0.21));
}

#[test]
fn closing_out_of_reach_grasps_nothing() {
    let mut s = base();
    s.ee = [0.5 + GRASP_RADIUS + 0.001, 0.2];
    s.step([0.0, 0.0, 1.0], &PH);
    assert_eq!(s.held, Held::Nothing);
    assert!(s.closed);
}

#[test]
fn grip_threshold_is_strictly_positive() {
    let mut s = base();
    s.ee = [0.5, 0.2];
    s.step([0.0, 0.0, 0.0], &PH);
    assert!(!s.closed, "grip = 0 means open");
    s.step([0.0, 0.0, 1e-6], &PH);
    assert!(s.closed);
}

fn holding(b: usize, at: V2) -> Scene {
    let mut s = base();
    s.ee = at;
    s.closed = true;
    s.held = Held::Block(b as u8);
    s.blocks[b] = at;
    s
}

#[test]
fn release_within_tolerance_stacks() {
    let mut s = holding(GREEN, [0.2 + 0.005, 0.2]);
    s.step([0.0, 0.0, -1.0], &PH);
    assert_eq!(s.held, Held::Nothing);
    assert_eq!(s.on[GREEN], Some(RED as u8));
    assert!(Task::StackGreenOnRed.success(&s, &PH));
}

#[test]
fn release_by_a_moving_hand_slides_off_even_when_centred() {
    // 0.006 of travel > steady 0.005; the block ends centred but the hand was not still.
    let mut s = holding(GREEN, [0.2 - 0.006, 0.2]);
    s.step([0.6, 0.0, -1.0], &PH);
    assert!(close(s.moved, 0.006));
    assert_eq!(s.on[GREEN], None);
    assert!(close(
        dist(s.blocks[GREEN], s.blocks[RED]),
        2.0 * BLOCK_RADIUS
    ));
    // At exactly the steady limit it stacks.
    let mut s = holding(GREEN, [0.2 - 0.005, 0.2]);
    s.step([0.5, 0.0, -1.0], &PH);
    assert_eq!(s.on[GREEN], Some(RED as u8));
}

#[test]
fn a_moving_hand_does_not_press() {
    let mut s = base();
    s.ee = add(s.buttons[RED_BUTTON], [-0.008, 0.0]);
    s.closed = true;
    s.step([0.8, 0.0, 1.0], &PH);
    assert_eq!(s.lit, [false, false], "moved 0.008 > steady 0.005");
    assert!(!Task::PressRed.success(&s, &PH));
    s.step([0.0, 0.0, 1.0], &PH);
    assert_eq!(s.lit, [true, false]);
    assert!(Task::PressRed.success(&s, &PH));
}

#[test]
fn release_beyond_tolerance_slides_off_to_touching() {
    let mut s = holding(GREEN, [0.2 + 0.012, 0.2]);
    s.step([0.0, 0.0, -1.0], &PH);
    assert_eq!(s.on[GREEN], None);
    assert!(close(
        dist(s.blocks[GREEN], s.blocks[RED]),
        2.0 * BLOCK_RADIUS
    ));
    assert!(
        close(s.blocks[GREEN][0], 0.2 + 2.0 * BLOCK_RADIUS),
        "slides off along the offset"
    );
    assert!(close(s.blocks[RED][0], 0.2), "the support does not move");
    assert!(!Task::StackGreenOnRed.success(&s, &PH));
}

#[test]
fn stacked_block_rides_on_its_support_and_shields_it_from_grasping() {
    let mut s = base();
    s.on[GREEN] = Some(RED as u8);
    s.blocks[GREEN] = [0.2 + 0.003, 0.2];
    // Shove red to the right with the closed hand.
    s.ee = [0.12, 0.2];
    s.closed = true;
    for _ in 0..5 {
        s.step([1.0, 0.0, 1.0], &PH);
    }
    let moved = s.blocks[RED][0] - 0.2;
    assert!(moved > 0.01, "red was shoved");
    assert!(
        close(s.blocks[GREEN][0] - s.blocks[RED][0], 0.003),
        "green kept its offset"
    );
    // Closing over the stack picks the top block, never the support.
    let mut t = base();
    t.on[GREEN] = Some(RED as u8);
    t.blocks[GREEN] = [0.2 + 0.003, 0.2];
    t.ee = [0.2, 0.2];
    t.step([0.0, 0.0, 1.0], &PH);
    assert_eq!(t.held, Held::Block(GREEN as u8));
    assert_eq!(t.on[GREEN], None);
}

#[test]
fn table_blocks_never_overlap_after_a_shove() {
    let mut s = base();
    s.blocks[RED] = [0.44, 0.2]; // touching nothing yet: green is at 0.5 (gap 0.06 > 0.05)
    s.ee = [0.35, 0.2];
    s.closed = true;
    for _ in 0..6 {
        s.step([1.0, 0.0, 1.0], &PH);
    }
    assert!(dist(s.blocks[RED], s.blocks[GREEN]) >= 2.0 * BLOCK_RADIUS - 1e-4);
    assert!(s.blocks[GREEN][0] > 0.5, "red pushed green along");
}

#[test]
fn handle_grasp_slides_the_drawer_and_its_contents() {
    let mut s = base();
    s.ee = s.handle();
    s.in_drawer[BLUE] = true;
    s.blocks[BLUE] = [0.5, 0.9];
    s.step([0.0, 0.0, 1.0], &PH);
    assert_eq!(s.held, Held::Handle);
    for _ in 0..4 {
        s.step([0.7, -1.0, 1.0], &PH);
    }
    let want = 4.0 * 0.01 / DRAWER_TRAVEL;
    assert!(close(s.opening, want), "opening {}", s.opening);
    assert_eq!(
        s.ee,
        s.handle(),
        "the hand follows the handle; x is held on the rail"
    );
    assert!(close(s.blocks[BLUE][1], 0.9 - 0.04));
    for _ in 0..40 {
        s.step([0.0, -1.0, 1.0], &PH);
    }
    assert_eq!(s.opening, 1.0, "the drawer stops at full travel");
    assert!(
        !Task::OpenDrawer.success(&s, &PH),
        "a drawer still in hand is not yet opened"
    );
    s.step([0.0, 0.0, -1.0], &PH);
    assert_eq!(s.held, Held::Nothing);
    assert!(Task::OpenDrawer.success(&s, &PH));
    s.step([0.0, 1.0, 0.0], &PH);
    assert_eq!(s.opening, 1.0, "a released drawer stays put");
}

#[test]
fn block_released_over_the_open_drawer_falls_in_and_rides_it_shut() {
    let mut s = base();
    s.opening = 1.0;
    let centre = [0.5, 0.5 * (s.drawer_front() + CABINET_FRONT)];
    let mut s = Scene {
        ee: centre,
        closed: true,
        held: Held::Block(BLUE as u8),
        ..s
    };
    s.blocks[BLUE] = centre;
    s.step([0.0, 0.0, -1.0], &PH);
    assert!(s.in_drawer[BLUE]);
    assert!(Task::BlueInDrawer.success(&s, &PH));
    // Grab the handle and shut the drawer: the block moves in by the full travel.
    s.ee = s.handle();
    s.step([0.0, 0.0, 1.0], &PH);
    for _ in 0..20 {
        s.step([0.0, 1.0, 1.0], &PH);
    }
    assert_eq!(s.opening, 0.0);
    assert!(close(s.blocks[BLUE][1], centre[1] + DRAWER_TRAVEL));
    assert!(
        !Task::CloseDrawer.success(&s, &PH),
        "the handle is still held"
    );
    s.step([0.0, 0.0, -1.0], &PH);
    assert!(Task::CloseDrawer.success(&s, &PH));
}

#[test]
fn block_released_over_the_closed_cabinet_is_pushed_out_of_its_footprint() {
    let mut s = holding(BLUE, [0.5, 0.9]);
    s.step([0.0, 0.0, -1.0], &PH);
    assert!(!s.in_drawer[BLUE]);
    assert!(
        close(s.blocks[BLUE][1], CABINET_FRONT - BLOCK_RADIUS),
        "{:?}",
        s.blocks[BLUE]
    );
}

#[test]
fn opening_drawer_pushes_a_block_in_front_of_it() {
    let mut s = base();
    s.blocks[RED] = [0.52, CABINET_FRONT - BLOCK_RADIUS - 0.01];
    s.ee = s.handle();
    s.step([0.0, 0.0, 1.0], &PH);
    for _ in 0..8 {
        s.step([0.0, -1.0, 1.0], &PH);
    }
    assert!(s.blocks[RED][1] <= s.drawer_front() - BLOCK_RADIUS + EPS);
    assert!(close(s.blocks[RED][0], 0.52));
}

#[test]
fn buttons_latch_and_remember_which_lit_first() {
    let mut s = base();
    s.ee = s.buttons[BLUE_BUTTON];
    s.step([0.0, 0.0, -1.0], &PH);
    assert_eq!(s.lit, [false, false], "an open gripper does not press");
    s.step([0.0, 0.0, 1.0], &PH);
    assert_eq!(s.lit, [false, true]);
    assert_eq!(s.first_lit, Some(BLUE_BUTTON as u8));
    s.ee = s.buttons[RED_BUTTON];
    s.step([0.0, 0.0, 1.0], &PH);
    assert_eq!(s.lit, [true, true]);
    assert_eq!(s.first_lit, Some(BLUE_BUTTON as u8));
    assert!(Task::PressRed.success(&s, &PH));
    // Blue was first, so the ordered task can no longer succeed.
    s.ee = s.buttons[BLUE_BUTTON];
    s.step([0.0, 0.0, 1.0], &PH);
    assert!(!Task::PressRedThenBlue.success(&s, &PH));
    s.step([0.0, 0.0, -1.0], &PH);
    assert_eq!(s.lit, [true, true], "lights stay on after release");
}

#[test]
fn press_needs_a_closed_empty_gripper_inside_the_radius() {
    let mut s = base();
    s.closed = true;
    s.ee = add(s.buttons[RED_BUTTON], [PH.button_radius - 0.001, 0.0]);
    assert!(Task::PressRed.success(&s, &PH));
    s.ee = add(s.buttons[RED_BUTTON], [PH.button_radius + 0.001, 0.0]);
    assert!(!Task::PressRed.success(&s, &PH));
    s.ee = s.buttons[RED_BUTTON];
    s.closed = false;
    assert!(!Task::PressRed.success(&s, &PH));
    s.closed = true;
    s.held = Held::Block(GREEN as u8);
    assert!(
        !Task::PressRed.success(&s, &PH),
        "a hand holding a block does not press"
    );
}

#[test]
fn ordered_press_needs_red_first_and_blue_pressed_now() {
    let mut s = base();
    s.closed = true;
    s.ee = s.buttons[BLUE_BUTTON];
    s.lit = [true, true];
    s.first_lit = Some(RED_BUTTON as u8);
    assert!(Task::PressRedThenBlue.success(&s, &PH));
    s.ee = s.buttons[RED_BUTTON];
    assert!(!Task::PressRedThenBlue.success(&s, &PH));
}

#[test]
fn zone_predicates_use_the_zone_radius_and_exclude_held_blocks() {
    let mut s = base();
    s.blocks[RED] = add(s.zone, [ZONE_RADIUS - 0.001, 0.0]);
    assert!(Task::PlaceRed.success(&s, &PH));
    s.blocks[RED] = add(s.zone, [ZONE_RADIUS + 0.001, 0.0]);
    assert!(!Task::PlaceRed.success(&s, &PH));
    s.blocks[RED] = s.zone;
    s.held = Held::Block(RED as u8);
    assert!(!Task::PlaceRed.success(&s, &PH));
    s.held = Held::Nothing;
    s.blocks[GREEN] = s.zone;
    assert!(Task::PushGreen.success(&s, &PH));
    s.on[GREEN] = Some(RED as u8);
    assert!(
        !Task::PushGreen.success(&s, &PH),
        "pushing means on the table"
    );
}

#[test]
fn drawer_thresholds() {
    let mut s = base();
    s.opening = OPEN_AT;
    assert!(Task::OpenDrawer.success(&s, &PH) && !Task::CloseDrawer.success(&s, &PH));
    s.opening = OPEN_AT - 0.01;
    assert!(!Task::OpenDrawer.success(&s, &PH));
    s.opening = CLOSED_AT;
    assert!(Task::CloseDrawer.success(&s, &PH));
}

#[test]
fn observation_layout_matches_the_documented_indices() {
    let mut s = base();
    s.ee = [0.25, 0.75];
    s.closed = true;
    s.held = Held::Block(BLUE as u8);
    s.blocks[BLUE] = s.ee;
    s.on[GREEN] = Some(RED as u8);
    s.in_drawer[RED] = true;
    s.opening = 0.5;
    s.lit = [true, false];
    s.first_lit = Some(RED_BUTTON as u8);
    let mut o = [9.0f32; obs::OBS_DIM];
    obs::write(&s, &mut o);
    let want: [f32; obs::OBS_DIM] = [
        -0.5,
        0.5,
        1.0,
        -1.0, // effector, gripper, handle
        -0.6,
        -0.6,
        -1.0,
        1.0,
        -1.0, // red: (0.2, 0.2), in drawer
        0.0,
        -0.6,
        -1.0,
        -1.0,
        1.0, // green: (0.5, 0.2), stacked
        -0.5,
        0.5,
        1.0,
        -1.0,
        -1.0, // blue: held at the effector
        0.0,
        0.0,
        0.0,
        2.0 * (CABINET_FRONT - 0.08 - HANDLE_OFFSET) - 1.0, // drawer half open
        -0.6,
        0.0,
        1.0,
        0.6,
        0.0,
        -1.0, // buttons
        1.0,  // red lit first
        0.0,
        -0.1, // zone (0.5, 0.45)
    ];
    for (i, (g, w)) in o.iter().zip(want.iter()).enumerate() {
        assert!(
            (g - w).abs() < 1e-5,
            "obs[{i}] ({}) = {g}, expected {w}",
            obs::OBS_FIELDS[i]
        );
    }
}

#[test]
fn expert_heads_straight_for_the_button_then_presses() {
    let mut s = base();
    s.ee = [0.5, 0.5];
    let a = expert::act(Task::PressRed, &s, &PH);
    assert_eq!(
        a,
        [-1.0, 0.0, -1.0],
        "full speed left, gripper open while travelling"
    );
    s.ee = [0.2 + 0.004, 0.5 + 0.003];
    let a = expert::act(Task::PressRed, &s, &PH);
    assert!(
        close(a[0], -0.4) && close(a[1], -0.3) && a[2] == 1.0,
        "{a:?}"
    );
}

#[test]
fn expert_releases_the_green_block_only_when_centred_over_red() {
    let s = holding(GREEN, [0.2 + 0.004, 0.2]);
    let a = expert::act(Task::StackGreenOnRed, &s, &PH);
    assert_eq!(a[2], 1.0, "0.004 off centre: keep holding and centre");
    let s = holding(GREEN, [0.2 + 0.002, 0.2]);
    let a = expert::act(Task::StackGreenOnRed, &s, &PH);
    assert_eq!(a, [0.0, 0.0, -1.0]);
}

#[test]
fn expert_drops_a_wrong_block_clear_of_the_target() {
    // Holding green right over red while the task wants red: carry green away first.
    let s = holding(GREEN, [0.22, 0.2]);
    let a = expert::act(Task::PlaceRed, &s, &PH);
    assert!(a[0] > 0.0 && a[2] == 1.0, "{a:?}");
    let s = holding(GREEN, [0.4, 0.2]);
    assert_eq!(expert::act(Task::PlaceRed, &s, &PH), [0.0, 0.0, -1.0]);
}

#[test]
fn expert_pushes_through_the_block_centre_towards_the_zone() {
    let mut s = base();
    s.zone = [0.5, 0.5];
    s.closed = true;
    s.ee = [0.5, 0.2 - PUSH_DIST];
    let a = expert::act(Task::PushGreen, &s, &PH);
    assert!(close(a[0], 0.0) && close(a[1], 1.0) && a[2] == 1.0, "{a:?}");
    // Off to the side of the line: open up and go round to the stand-off point.
    s.ee = [0.45, 0.2];
    let a = expert::act(Task::PushGreen, &s, &PH);
    assert_eq!(a[2], -1.0);
}
