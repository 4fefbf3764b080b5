//! Dates and times of the whole tool, in one place: the proleptic
//! Gregorian calendar (H. Hinnant's day-count algorithms), UTC throughout.
//! FITS `DATE-OBS`, INDI time stamps and the event log's clock are all
//! written and read here. Pure arithmetic on numbers of seconds: the shell
//! reads the clock and passes the seconds in (the core reads no clock).
//!
//! Written here rather than taken from a date crate: the tool needs four
//! formats and one parser of fixed ISO 8601 forms, no time zones, no leap
//! seconds (FITS and INDI times are UTC without them), and a few dozen
//! lines keep the core's dependencies to the science's.

/// Days from 1970-01-01 to a civil date (year, month 1–12, day 1–31).
pub fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The civil date (year, month, day) of a day count from 1970-01-01.
pub fn civil_from_days(z: i64) -> (i64, i64, i64) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + if m <= 2 { 1 } else { 0 };
    (y, m, d)
}

/// Whether `s` is `YYYY-MM-DDThh:mm:ss` exactly (a scene's start date).
pub fn is_iso_second(s: &str) -> bool {
    let b = s.as_bytes();
    if b.len() != 19 {
        return false;
    }
    let digits = [0, 1, 2, 3, 5, 6, 8, 9, 11, 12, 14, 15, 17, 18];
    digits.iter().all(|&i| b[i].is_ascii_digit())
        && b[4] == b'-'
        && b[7] == b'-'
        && b[10] == b'T'
        && b[13] == b':'
        && b[16] == b':'
}

/// `YYYY-MM-DDThh:mm:ss.fff` of a day count and the milliseconds into that
/// day.
fn iso_millis(days: i64, ms: i64) -> String {
    let (y, mo, d) = civil_from_days(days);
    format!(
        "{y:04}-{mo:02}-{d:02}T{:02}:{:02}:{:02}.{:03}",
        ms / 3_600_000,
        ms / 60_000 % 60,
        ms / 1000 % 60,
        ms % 1000
    )
}

/// FITS `DATE-OBS` for `t` seconds after `start` (`YYYY-MM-DDThh:mm:ss`),
/// with milliseconds; `None` when `start` is not of that form or `t` is
/// negative or not finite.
pub fn date_obs(start: &str, t: f64) -> Option<String> {
    if !is_iso_second(start) || !t.is_finite() || t < 0.0 {
        return None;
    }
    let num = |a: usize, b: usize| start[a..b].parse::<i64>().ok();
    let (y, mo, d) = (num(0, 4)?, num(5, 7)?, num(8, 10)?);
    let (h, mi, s) = (num(11, 13)?, num(14, 16)?, num(17, 19)?);
    let ms_total = ((h * 3600 + mi * 60 + s) as f64 * 1000.0 + (t * 1000.0).round()) as i64;
    Some(iso_millis(
        days_from_civil(y, mo, d) + ms_total.div_euclid(86_400_000),
        ms_total.rem_euclid(86_400_000),
    ))
}

/// An INDI time stamp (UTC, ISO 8601 without a zone, milliseconds) of
/// `secs` whole seconds and `millis` milliseconds since 1970.
pub fn indi_timestamp(secs: i64, millis: u32) -> String {
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    iso_millis(days, rem * 1000 + i64::from(millis.min(999)))
}

/// An ISO time stamp (`YYYY-MM-DDThh:mm:ss[.fff][Z]`, UTC, as INDI and
/// FITS write them) as seconds since 1970; `None` for anything else.
pub fn parse_iso(s: &str) -> Option<f64> {
    let (date, time) = s.trim().split_once('T')?;
    let mut d = date.split('-').map(|p| p.parse::<i64>().ok());
    let (y, m, day) = (d.next()??, d.next()??, d.next()??);
    let mut t = time.trim_end_matches('Z').split(':');
    let (hh, mm) = (
        t.next()?.parse::<i64>().ok()?,
        t.next()?.parse::<i64>().ok()?,
    );
    let ss: f64 = t.next()?.parse().ok()?;
    if !(1..=12).contains(&m) || !(1..=31).contains(&day) || !(0.0..61.0).contains(&ss) {
        return None;
    }
    let days = days_from_civil(y, m, day);
    Some((days * 86_400 + hh * 3600 + mm * 60) as f64 + ss)
}

/// `secs` since 1970 as `YYYY-MM-DD hh:mm:ss.sZ` (UTC, tenths of a
/// second, truncated): the event log's clock.
pub fn log_stamp(secs: f64) -> String {
    let d = if secs.is_finite() { secs.max(0.0) } else { 0.0 };
    let days = (d / 86_400.0).floor();
    let (y, m, day) = civil_from_days(days as i64);
    let s = d - days * 86_400.0;
    let tenths = (s * 10.0).floor() as u64;
    let (h, rest) = (tenths / 36_000, tenths % 36_000);
    let (mi, rest) = (rest / 600, rest % 600);
    format!(
        "{y:04}-{m:02}-{day:02} {h:02}:{mi:02}:{:02}.{}Z",
        rest / 10,
        rest % 10
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn date_obs_rolls_over_days() {
        assert_eq!(
            date_obs("2026-12-31T23:59:59", 1.25).as_deref(),
            Some("2027-01-01T00:00:00.250")
        );
        assert_eq!(
            date_obs("2026-01-01T00:00:00", 0.05).as_deref(),
            Some("2026-01-01T00:00:00.050")
        );
        assert_eq!(date_obs("2026-01-01", 0.0), None);
        assert_eq!(date_obs("2026-01-01T00:00:00", -1.0), None);
    }

    #[test]
    fn day_counts_round_trip_across_leap_years_and_centuries() {
        assert_eq!(days_from_civil(1970, 1, 1), 0);
        assert_eq!(days_from_civil(2000, 3, 1), 11_017);
        assert_eq!(civil_from_days(days_from_civil(2024, 2, 29)), (2024, 2, 29));
        for z in (-800_000..800_000).step_by(997) {
            let (y, m, d) = civil_from_days(z);
            assert_eq!(days_from_civil(y, m, d), z);
        }
    }

    #[test]
    fn the_formats_read_back_and_agree() {
        let secs = 1_797_344_004;
        let stamp = indi_timestamp(secs, 560);
        assert_eq!(stamp, "2026-12-15T14:13:24.560");
        assert_eq!(parse_iso(&stamp), Some(secs as f64 + 0.56));
        assert_eq!(parse_iso("2026-12-15T14:13:24Z"), Some(secs as f64));
        assert_eq!(parse_iso("2026-13-15T14:13:24"), None);
        assert_eq!(parse_iso("yesterday"), None);
        assert_eq!(log_stamp(secs as f64 + 0.56), "2026-12-15 14:13:24.5Z");
        assert_eq!(log_stamp(0.0), "1970-01-01 00:00:00.0Z");
        assert_eq!(
            date_obs("2026-12-15T14:13:24", 0.56).as_deref(),
            Some(stamp.as_str())
        );
    }
}
