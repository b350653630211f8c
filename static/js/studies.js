// The studies page: create a study from a template or an uploaded protocol file (JSON or YAML).
"use strict";
(() => {
  const form = document.getElementById("new-study");
  if (!form) return;
  const csrf = document.querySelector('meta[name="csrf-token"]').content;
  const slug = form.elements.slug;
  const slugError = document.getElementById("slug-error");

  // The browser checks the slug against its pattern; say the rule (the input's title) rather
  // than the browser's "match the requested format", in its bubble and under the form.
  function checkSlug() {
    slug.setCustomValidity("");
    const wrong = slug.validity.patternMismatch || slug.validity.tooLong;
    const message = slug.validity.valueMissing ? "Give the study a slug: " + slug.title + "."
      : wrong ? `"${slug.value}" is not a valid slug: use ${slug.title}.` : "";
    slug.setCustomValidity(message);
    return message;
  }
  slug.addEventListener("input", () => { if (!checkSlug()) slugError.hidden = true; });
  slug.addEventListener("invalid", () => {
    slugError.textContent = checkSlug() || slug.validationMessage;
    slugError.hidden = false;
  });

  // The server parses the file (JSON or YAML) and names what is wrong with it.
  async function createFromFile(data) {
    const upload = new FormData();
    upload.set("slug", data.get("slug"));
    if (data.get("name")) upload.set("name", data.get("name"));
    upload.set("protocol", data.get("protocol"));
    const response = await fetch("/api/studies/from-file", {
      method: "POST", body: upload, credentials: "same-origin",
      headers: { Accept: "application/json", "X-CSRF-Token": csrf },
    });
    const answer = await response.json().catch(() => null);
    if (!response.ok) throw new Error((answer && answer.detail) || `${response.status} ${response.statusText}`);
    return answer;
  }

  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const data = new FormData(form);
    const file = data.get("protocol");
    try {
      let study;
      if (file && file.size) study = await createFromFile(data);
      else {
        const body = { slug: data.get("slug"), template: data.get("template") };
        if (data.get("name")) body.name = data.get("name");
        study = await hcbench.api("POST", "/api/studies", body);
      }
      location.href = `/studies/${study.slug}`;
    } catch (error) {
      hcbench.showError(error);
    }
  });
})();
