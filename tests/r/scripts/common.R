# Shared by the cross-check scripts: read hcbench's exported CSVs and apply the default
# filters of the statistics (the same rows hcbench analyses), using nothing but the files.
suppressPackageStartupMessages(library(jsonlite))

# Options --measures=a,b and --levels=a,b (pooled.R, meta.R) may come anywhere: a benchmark's
# cells CSV has more columns than the measures asked of it, and its conditions have the
# benchmark's order (the direction of each contrast), not the alphabet's.
export_dir_arg <- function() {
  all <- commandArgs(trailingOnly = TRUE)
  options <- grepl("^--[a-z]+=", all)
  args <- all[!options]
  if (length(args) < 1) {
    stop("usage: Rscript SCRIPT.R EXPORT_DIR [OUT.json] [--measures=a,b] [--levels=a,b] (EXPORT_DIR from `hcbench export SLUG --out DIR`)")
  }
  listed <- function(name) {
    given <- sub(paste0("^--", name, "="), "", grep(paste0("^--", name, "="), all, value = TRUE))
    if (length(given) == 0) NULL else strsplit(given[[length(given)]], ",", fixed = TRUE)[[1]]
  }
  list(dir = args[[1]], out = if (length(args) >= 2) args[[2]] else NA_character_,
       measures = listed("measures"), levels = listed("levels"))
}

# The measures to analyse: those of --measures, else every column but the keys.
measure_columns <- function(cells, args) {
  if (!is.null(args$measures)) {
    missing <- setdiff(args$measures, names(cells))
    if (length(missing)) stop(sprintf("no column %s in cells.csv", paste(missing, collapse = ", ")))
    return(args$measures)
  }
  setdiff(names(cells), c("study", "participant", "condition"))
}

read_export <- function(dir, name) {
  path <- file.path(dir, paste0(name, ".csv"))
  if (!file.exists(path)) stop(sprintf("%s is missing: export the study with `hcbench export SLUG --out %s`", path, dir))
  read.csv(path, stringsAsFactors = FALSE, na.strings = c("", "NA"))
}

# The default filters of GET /statistics (include_aborted=false): visits with status
# 'aborted' and every visit of a withdrawn participant are left out.
study_data <- function(dir) {
  trials <- read_export(dir, "trials")
  responses <- read_export(dir, "responses")
  participants <- read_export(dir, "participants")
  withdrawn <- participants$participant[participants$status == "withdrawn"]
  visit_status <- unique(trials[, c("session_id", "session_status")])
  aborted <- visit_status$session_id[visit_status$session_status == "aborted"]
  if (!"session_status" %in% names(responses)) {
    responses$session_status <- visit_status$session_status[match(responses$session_id, visit_status$session_id)]
  }
  keep_trial <- !(trials$session_id %in% aborted) & !(trials$participant %in% withdrawn)
  keep_resp <- !(responses$session_id %in% aborted) & !(responses$participant %in% withdrawn)
  trials <- trials[keep_trial, ]
  responses <- responses[keep_resp, ]
  factors <- sub("_norm$", "", grep("_norm$", names(responses), value = TRUE))
  metrics <- c("R_extra_r", "R_extra_h", "R_dist", "R_succ", "R_haza", "R_dec")
  # Analysed trials: completed; robot metrics over the robot conditions only.
  robot <- trials[trials$status == "completed" & trials$condition_kind == "robot", ]
  list(
    trials = trials, responses = responses, robot = robot,
    factors = paste0(factors, "_norm"), metrics = metrics,
    robot_conditions = unique(robot$condition)
  )
}

write_result <- function(result, out) {
  text <- toJSON(result, auto_unbox = TRUE, digits = NA, na = "null", null = "null")
  if (is.na(out)) cat(text, "\n") else writeLines(text, out)
}

num <- function(x) if (length(x) == 0 || is.na(x)) NA_real_ else as.numeric(x)
