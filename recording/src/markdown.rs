//! Markdown tables of scores (a bench's `summary.md`, the recordings' scores view): cells
//! escaped so that tables render, and the check that they do.

/// `text` as one cell of a Markdown table: a bare `|` would end the cell (a metric such as
/// `mean |v - target|` would break the whole table), so it is escaped.
pub fn cell(text: &str) -> String {
    text.replace('|', "\\|")
}

/// Checks that every table in `markdown` renders: each row has as many cells as its
/// header (a bare `|` inside a cell adds one). The first row that does not is the error.
pub fn check_tables(markdown: &str) -> Result<(), String> {
    let cells = |line: &str| {
        let inner = line.trim().trim_start_matches('|');
        let inner = inner.strip_suffix('|').unwrap_or(inner);
        let bare = inner
            .match_indices('|')
            .filter(|(i, _)| !inner[..*i].ends_with('\\'))
            .count();
        bare + 1
    };
    let mut header: Option<usize> = None;
    for line in markdown.lines() {
        let row = line.trim_start().starts_with('|');
        match (row, header) {
            (true, None) => header = Some(cells(line)),
            (true, Some(n)) if cells(line) != n => {
                return Err(format!("`{line}` has {} cells where its header has {n}", cells(line)))
            }
            (false, _) => header = None,
            _ => {}
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metric_names_with_bars_make_tables_that_render() {
        let metric = "mean |v - target| after step 50";
        let broken = format!("| learner | {metric} |\n| --- | --- |\n| a | 0.1 |\n");
        assert!(check_tables(&broken).is_err());
        let fixed = format!(
            "| learner | {} |\n| --- | --- |\n| a | 0.1 |\n\nprose | with a bar\n",
            cell(metric)
        );
        assert_eq!(check_tables(&fixed), Ok(()));
    }
}
