# Repeated-measures ANOVA of every RoSAS factor (responses) and robot metric (completed robot
# trials) with afex::aov_ez, Greenhouse-Geisser correction: F, df1, df2, p, p_gg, eps_gg.
# Usage: Rscript rm_anova.R EXPORT_DIR [OUT.json]
script_dir <- dirname(normalizePath(sub("^--file=", "", grep("^--file=", commandArgs(FALSE), value = TRUE)[1])))
source(file.path(script_dir, "common.R"))
suppressPackageStartupMessages(library(afex))

rm_anova_row <- function(data, dv, group) {
  # Repeated trials of a participant in a condition: the mean of the non-missing values
  # (aggregate's formula interface drops missing rows first).
  cells <- aggregate(as.formula(paste(dv, "~ participant + condition")), data = data, FUN = mean)
  # Complete cases: a participant missing a condition is left out of this measure.
  k <- length(unique(cells$condition))
  counts <- table(cells$participant)
  cells <- cells[cells$participant %in% names(counts)[counts == k], ]
  row <- list(group = group, metric = dv, n_subjects = length(unique(cells$participant)))
  fit <- tryCatch(
    suppressMessages(suppressWarnings(aov_ez(
      id = "participant", dv = dv, data = cells, within = "condition",
      anova_table = list(correction = "none", es = "pes")
    ))),
    error = function(e) e
  )
  if (inherits(fit, "error")) return(c(row, list(error = conditionMessage(fit))))
  plain <- anova(fit, correction = "none", es = "pes")
  gg <- anova(fit, correction = "GG")
  df1 <- plain[["num Df"]][1]
  c(row, list(
    F = plain[["F"]][1], df1 = df1, df2 = plain[["den Df"]][1], p = plain[["Pr(>F)"]][1],
    p_gg = gg[["Pr(>F)"]][1], eps_gg = gg[["num Df"]][1] / df1, np2 = plain[["pes"]][1]
  ))
}

args <- export_dir_arg()
d <- study_data(args$dir)
rows <- c(
  lapply(d$factors, function(f) rm_anova_row(d$responses, f, "factor")),
  lapply(d$metrics, function(m) rm_anova_row(d$robot, m, "metric"))
)
write_result(list(tool = paste("afex", packageVersion("afex")), rm_anova = rows), args$out)
