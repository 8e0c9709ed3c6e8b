//! Key handling the screens share: moving through a list, opening a prompt.

use crate::app::model::*;
use crossterm::event::KeyCode;

pub(super) fn move_selection(selected: &mut usize, len: usize, code: KeyCode) -> bool {
    let last = len.saturating_sub(1);
    *selected = match code {
        KeyCode::Up => selected.saturating_sub(1),
        KeyCode::Down => (*selected + 1).min(last),
        KeyCode::PageUp => selected.saturating_sub(10),
        KeyCode::PageDown => (*selected + 10).min(last),
        KeyCode::Home => 0,
        KeyCode::End => last,
        _ => return false,
    };
    true
}

pub(super) fn input(purpose: Input, text: impl Into<String>) -> Option<Overlay> {
    Some(Overlay::Input {
        purpose,
        text: text.into(),
        error: None,
    })
}
