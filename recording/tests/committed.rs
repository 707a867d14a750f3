//! The recordings committed under `results/` read back as a reader's viewer shows them:
//! each its own recording ids, every view's entities there, no entity on a timeline its
//! layout does not open on, every replayed episode with its θ, and tables that render.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Every `recording.rrd` under `dir`.
fn recordings(dir: &Path, found: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let path = entry.path();
        if path.is_dir() && path.file_name().is_some_and(|n| n != "cells") {
            recordings(&path, found);
        } else if path.file_name().is_some_and(|n| n == "recording.rrd") {
            found.push(path);
        }
    }
}

#[test]
fn committed_recordings_show_what_their_layouts_promise() {
    let results = Path::new(env!("CARGO_MANIFEST_DIR")).join("../results");
    let mut files = Vec::new();
    recordings(&results, &mut files);
    assert!(files.len() >= 17, "{files:?}");
    let mut owners: BTreeMap<String, PathBuf> = BTreeMap::new();
    for path in &files {
        let c = recording::read_back(path).unwrap();
        let at = path.display();
        // Two benches' recordings never merge in a viewer.
        assert_eq!(c.recording_ids.len(), 2, "{at}: the episodes and the curves");
        for id in &c.recording_ids {
            if let Some(other) = owners.insert(id.clone(), path.clone()) {
                panic!("{at} and {} share the recording id {id}", other.display());
            }
        }
        // Every view shows something, and none mixes the two recordings' timelines.
        assert!(c.views.len() > 4, "{at}: {:?}", c.views);
        for view in c.views.values() {
            let unmatched = view.unmatched(&c.entities);
            assert!(
                unmatched.is_empty(),
                "{at}: view {:?} shows nothing for {unmatched:?}",
                view.name
            );
            let of = |root: &str| {
                view.queries
                    .iter()
                    .any(|q| q.contains(root) || view.origin.starts_with(root))
            };
            assert!(
                !(of("/eval/") && of("/train/")),
                "{at}: view {:?} mixes timelines",
                view.name
            );
        }
        for (entity, timelines) in &c.timelines {
            let own = match entity {
                e if e.starts_with("/eval/") => "step",
                e if e.starts_with("/train/") => recording::PROGRESS,
                _ => continue,
            };
            assert!(timelines.iter().all(|t| t == own), "{at}: {entity} on {timelines:?}");
        }
        // Every replayed episode, with its θ and every learner's seed 0 in it.
        let episodes: BTreeSet<&str> = c
            .entities
            .iter()
            .filter_map(|e| e.strip_prefix("/eval/")?.split('/').next())
            .collect();
        assert_eq!(episodes.len(), 4, "{at}: {episodes:?}");
        let learners: BTreeSet<&str> = c
            .entities
            .iter()
            .filter_map(|e| e.strip_prefix("/train/")?.split('/').next())
            .filter(|l| *l != "reference")
            .collect();
        assert!(!learners.is_empty(), "{at}: no curves");
        for episode in &episodes {
            assert!(
                c.entities
                    .iter()
                    .any(|e| e.starts_with(&format!("/eval/{episode}/theta/"))),
                "{at}: {episode} has no θ"
            );
            for learner in &learners {
                let mine = format!("/eval/{episode}/{learner}/seed0/");
                assert!(
                    c.entities.iter().any(|e| e.starts_with(&mine)),
                    "{at}: {learner} is not replayed in {episode}"
                );
            }
        }
        let scores = c.texts.get("/summary").unwrap_or_else(|| panic!("{at}: no scores"));
        assert_eq!(recording::markdown::check_tables(scores), Ok(()), "{at}");
        let table = std::fs::read_to_string(path.with_file_name("summary.md")).unwrap();
        assert_eq!(recording::markdown::check_tables(&table), Ok(()), "{at}: summary.md");
    }
}
