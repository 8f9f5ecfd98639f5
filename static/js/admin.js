// /admin: researcher login, participants and progress, enrolment links, and a download button
// for every CSV export. Downloads are plain links: the login's session cookie authorises them,
// so a large export (steps) streams to disk instead of through page memory.

import { ApiError, adminApi } from "./api.js";
import { el } from "./game.js";

/** The exports of study/export_schema.py, used when the server does not list them itself. */
export const DEFAULT_EXPORTS = Object.freeze([
  { name: "participants", filename: "participants.csv", doc: "One row per enrolled participant." },
  { name: "assignments", filename: "assignments.csv", doc: "Counterbalancing: every participant's planned rounds." },
  { name: "rounds", filename: "rounds.csv", doc: "One row per round attempt." },
  { name: "steps", filename: "steps.csv", doc: "One row per played tick (large)." },
  { name: "questionnaires", filename: "questionnaires.csv", doc: "One row per questionnaire answer." },
  { name: "human_ai_trials", filename: "human_ai_trials.csv", doc: "Human-AI transitions shaped like the 2019 trials." },
]);

const app = document.getElementById("app");

start();

async function start() {
  try {
    const session = await adminApi.session();
    await dashboard(session.username);
  } catch (exc) {
    if (exc instanceof ApiError && exc.status === 401) loginView();
    else if (exc instanceof ApiError && exc.status === 404) loginView("The server has no admin login yet (issue 7).");
    else loginView(exc.detail || String(exc));
  }
}

function loginView(message = "") {
  const user = el("input", { type: "text", id: "username", name: "username", autocomplete: "username", required: true });
  const pass = el("input", { type: "password", id: "password", name: "password", autocomplete: "current-password",
    required: true });
  const error = el("div", { class: "error-summary", role: "alert", tabindex: "-1", hidden: !message }, message);
  const submit = el("button", { type: "submit", class: "primary" }, "Log in");
  const form = el("form", { class: "card", novalidate: true, "aria-labelledby": "login-title" },
    el("h1", { id: "login-title" }, "Researcher login"), error,
    el("label", { class: "field", for: "username" }, el("span", {}, "User name"), user),
    el("label", { class: "field", for: "password" }, el("span", {}, "Password"), pass),
    el("div", { class: "actions" }, submit));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    const missing = [user, pass].filter((i) => !i.value);
    [user, pass].forEach((i) => i.setAttribute("aria-invalid", String(!i.value)));
    if (missing.length) {
      error.textContent = "Please enter your user name and password.";
      error.hidden = false;
      missing[0].focus();
      return;
    }
    submit.disabled = true;
    try {
      await adminApi.login(user.value, pass.value);
      await dashboard(user.value);
    } catch (exc) {
      submit.disabled = false;
      error.textContent = exc instanceof ApiError && exc.status === 401 ? "Wrong user name or password." : exc.detail || String(exc);
      error.hidden = false;
      pass.value = "";
      error.focus();
    }
  });
  app.replaceChildren(form);
  document.title = "Researcher login – E3T study";
  user.focus();
}

async function dashboard(username) {
  document.title = "Participants – E3T study";
  const h1 = el("h1", { tabindex: "-1" }, "Participants and progress");
  const logout = el("button", { type: "button" }, "Log out");
  logout.addEventListener("click", async () => {
    try { await adminApi.logout(); } catch { /* the cookie is cleared either way */ }
    loginView();
  });
  const header = el("div", { class: "actions" }, el("span", { class: "muted" }, `Logged in as ${username}`), logout);
  const exportsBox = el("section", { class: "card", "aria-labelledby": "exports-title" },
    el("h2", { id: "exports-title" }, "Download the data (CSV, true agent names)"));
  const enrolBox = enrolForm();
  const table = el("section", { "aria-labelledby": "participants-title" },
    el("h2", { id: "participants-title" }, "Participants"), el("p", { role: "status" }, "Loading…"));
  const totals = el("section", { "aria-label": "Totals", class: "totals" });
  app.replaceChildren(h1, header, totals, exportsBox, enrolBox, table);
  app.classList.add("wide");
  h1.focus();

  const exports = await adminApi.exports().then((r) => r.exports).catch(() => DEFAULT_EXPORTS);
  const list = el("div", { class: "exports" });
  for (const x of exports) {
    const url = x.url || `/api/admin/exports/${encodeURIComponent(x.name)}.csv`;
    list.append(el("a", { class: "button primary", href: url, download: x.filename, title: x.doc || "",
      "data-export": x.name }, `⬇ ${x.filename}`));
  }
  exportsBox.append(list, el("p", { class: "muted" }, "The same files come from the command line: e3t-study export --out DIR"));
  await loadParticipants(table, totals);
  enrolBox.onEnrolled = () => loadParticipants(table, totals);
}

async function loadParticipants(section, totalsBox) {
  let data;
  try {
    data = await adminApi.participants();
  } catch (exc) {
    section.replaceChildren(section.firstChild, el("p", { class: "error-summary", role: "alert" },
      `Could not load participants: ${exc.detail || exc}`));
    return;
  }
  const t = data.totals || {};
  totalsBox.replaceChildren(...[["Enrolled", t.enrolled], ["In progress", t.in_progress], ["Done", t.done],
    ["Withdrawn", t.withdrawn], ["Rounds played", t.rounds_completed], ["Questionnaires", t.questionnaires]]
    .map(([k, v]) => el("div", {}, el("strong", {}, String(v ?? 0)), k)));
  const rows = data.participants || [];
  const table = el("table");
  table.append(el("caption", { class: "visually-hidden" }, "Every participant's stage and progress"));
  const head = el("tr");
  ["#", "External id", "Stage", "Rounds", "Questionnaires", "Last activity", "Link"].forEach((h) =>
    head.append(el("th", { scope: "col" }, h)));
  table.append(el("thead", {}, head));
  const body = el("tbody");
  for (const p of rows) {
    const link = el("a", { href: p.link }, "open");
    body.append(el("tr", {}, el("td", {}, String(p.index)), el("td", {}, p.external_id || "–"),
      el("td", {}, p.stage), el("td", {}, `${p.rounds_completed} of ${p.rounds_total}${p.rounds_skipped ? ` (${p.rounds_skipped} skipped)` : ""}`),
      el("td", {}, `${p.questionnaires_done} of ${p.layouts_total}`), el("td", {}, p.last_event_at || "–"),
      el("td", {}, link)));
  }
  table.append(body);
  const others = Object.entries(data.other_protocols || {});
  const note = others.length ? [el("p", { class: "muted", "data-other-protocols": "" },
    `Not shown (assigned under another protocol than this server runs): ${others.map(([k, n]) => `${n} under ${k}`).join(", ")}.`)] : [];
  section.replaceChildren(section.firstChild, rows.length ? table : el("p", {}, "No participants yet."), ...note);
}

function enrolForm() {
  const ext = el("input", { type: "text", id: "external-id", name: "external_id", autocomplete: "off" });
  const status = el("div", { role: "status", class: "status-line" });
  const submit = el("button", { type: "submit", class: "primary" }, "Create a participant link");
  const form = el("form", { class: "card", "aria-labelledby": "enrol-title" },
    el("h2", { id: "enrol-title" }, "Enrol a participant"),
    el("label", { class: "field", for: "external-id" }, el("span", {}, "External id (optional, e.g. a Prolific id)"), ext),
    el("div", { class: "actions" }, submit), status);
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    submit.disabled = true;
    try {
      const result = await adminApi.enrol(ext.value.trim());
      const made = result.participants || [];
      status.replaceChildren(...made.map((p) => el("p", {}, `Participant ${p.index}: `,
        el("a", { href: p.link }, new URL(p.link, location.href).href))));
      ext.value = "";
      form.onEnrolled?.();
    } catch (exc) {
      status.replaceChildren(el("p", { class: "error-text" }, exc.detail || String(exc)));
    } finally {
      submit.disabled = false;
    }
  });
  return form;
}
