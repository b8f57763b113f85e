//! Dates moved by a whole number of days (the Modified Dates option): DA values (`YYYYMMDD`, the old
//! `YYYY.MM.DD`, ranges `A-B`) and the date part of DT values; the rest of a DT (time, fraction, UTC offset)
//! is kept, and so is every TM.

use chrono::{Duration, NaiveDate};

/// `value` (one DA or DT value) moved by `days`, or `None` when it is not a date this can move (then the caller
/// removes it rather than keep it as it was).
pub fn shift_date(value: &str, days: i64) -> Option<String> {
    let value = value.trim_end_matches(['\0', ' ']).trim();
    if value.is_empty() {
        return Some(String::new());
    }
    if let Some((from, to)) = value.split_once('-').filter(|_| value.len() <= 17) {
        let shift_side = |s: &str| -> Option<String> {
            if s.is_empty() {
                Some(String::new())
            } else {
                shift_one(s, days)
            }
        };
        return Some(format!("{}-{}", shift_side(from)?, shift_side(to)?));
    }
    shift_one(value, days)
}

fn shift_one(value: &str, days: i64) -> Option<String> {
    let compact: String;
    let value = if value.len() == 10 && value.as_bytes()[4] == b'.' && value.as_bytes()[7] == b'.' {
        compact = value.replace('.', "");
        compact.as_str()
    } else {
        value
    };
    let date_part = value.get(..8)?;
    if !date_part.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let date = NaiveDate::parse_from_str(date_part, "%Y%m%d").ok()?;
    let moved = date.checked_add_signed(Duration::days(days))?;
    Some(format!("{}{}", moved.format("%Y%m%d"), &value[8..]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_move_across_months_leap_days_and_years() {
        assert_eq!(shift_date("20240301", -1).as_deref(), Some("20240229"));
        assert_eq!(shift_date("20230301", -1).as_deref(), Some("20230228"));
        assert_eq!(shift_date("20240101", -366).as_deref(), Some("20221231"));
        assert_eq!(shift_date("2024.03.01", -1).as_deref(), Some("20240229"));
        assert_eq!(shift_date("20240301 ", 0).as_deref(), Some("20240301"));
    }

    #[test]
    fn datetimes_keep_their_time_and_offset() {
        assert_eq!(
            shift_date("20240301093015.123456+0100", -1).as_deref(),
            Some("20240229093015.123456+0100")
        );
    }

    #[test]
    fn ranges_move_both_ends() {
        assert_eq!(
            shift_date("20240301-20240310", -1).as_deref(),
            Some("20240229-20240309")
        );
        assert_eq!(shift_date("-20240310", -1).as_deref(), Some("-20240309"));
    }

    #[test]
    fn what_is_no_date_is_not_moved() {
        assert_eq!(shift_date("2024", -1), None);
        assert_eq!(shift_date("20241301", -1), None);
        assert_eq!(shift_date("ANONYMOUS", -1), None);
        assert_eq!(shift_date("", -1).as_deref(), Some(""));
    }
}
