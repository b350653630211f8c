# Random-effects meta-analysis of per-study paired contrasts with metafor, from a cells CSV
# (one row per study x participant x condition, one column per measure): what an analyst does
# with a benchmark's pooled cells. Usage: Rscript meta.R DIR OUT.json [--measures=a,b]
# [--levels=a,b] (reads DIR/cells.csv; --levels orders the conditions, default alphabetical).
suppressPackageStartupMessages({ library(metafor); library(jsonlite) })
script_dir <- dirname(normalizePath(sub("^--file=", "", grep("^--file=", commandArgs(FALSE), value = TRUE)[1])))
source(file.path(script_dir, "common.R"))
args <- export_dir_arg()
cells <- read_export(args$dir, "cells")
measures <- measure_columns(cells, args)
levels <- if (is.null(args$levels)) sort(unique(cells$condition)) else args$levels
out <- list()
for (m in measures) {
  for (i in seq_len(length(levels) - 1)) for (j in (i + 1):length(levels)) {
    a <- levels[i]; b <- levels[j]
    wa <- cells[cells$condition == a, c("study", "participant", m)]
    wb <- cells[cells$condition == b, c("study", "participant", m)]
    pairs <- merge(wa, wb, by = c("study", "participant"))
    pairs$d <- pairs[[paste0(m, ".x")]] - pairs[[paste0(m, ".y")]]
    pairs <- pairs[!is.na(pairs$d), ]  # e.g. a robot metric has no value in a human condition
    if (nrow(pairs) == 0) next
    per <- do.call(rbind, lapply(split(pairs$d, pairs$study), function(d)
      data.frame(yi = mean(d), vi = var(d) / length(d), n = length(d))))
    # A study needs 2 pairs and some spread to have a sampling variance; pooling needs 2 studies.
    per <- per[per$n >= 2 & per$vi > 0, ]
    if (nrow(per) < 2) next
    for (method in c("REML", "DL")) {
      fit <- rma(yi, vi, data = per, method = method, control = list(threshold = 1e-14, maxiter = 10000))
      pr <- predict(fit)
      out[[length(out) + 1]] <- list(measure = m, a = a, b = b, method = method,
        estimate = as.numeric(fit$b), se = fit$se, tau2 = fit$tau2, i2 = fit$I2, h2 = fit$H2,
        q = fit$QE, q_p = fit$QEp, pi_low = pr$pi.lb, pi_high = pr$pi.ub, ci_low = fit$ci.lb,
        ci_high = fit$ci.ub, studies = fit$k)
    }
  }
}
writeLines(toJSON(out, auto_unbox = TRUE, digits = NA), args$out)
