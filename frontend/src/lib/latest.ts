// Answers that can overtake each other. A view asks the server again on every event, every few seconds and
// after every action, and a slow answer to an older question can arrive after a newer one: shown, it would
// bring back what was true before (a paused job with its stop's message, just after Resume was answered).
// Each question takes a ticket in the order it is asked; an answer is used only if no answer to a later
// question is on the page already.
export class Latest {
  private asked = 0;
  private shown = 0;

  ticket(): number {
    this.asked += 1;
    return this.asked;
  }

  // true if the answer to `ticket` may be shown (and from now on it is the one shown); the same ticket may
  // be used again, for a second part of the same answer
  fresh(ticket: number): boolean {
    if (ticket < this.shown) return false;
    this.shown = ticket;
    return true;
  }
}
