//! `carina user add` and `carina token add`: making accounts and API tokens from the machine carina runs on
//! (whoever can run this command can already read carina's database).

use std::io::BufRead;

use crate::domain::{ProjectId, UserName};
use crate::services::accounts::{
    add_user, issue_login_ticket, issue_token, random_text, TICKET_MS,
};
use crate::store::AccountStore;

#[derive(Debug, clap::Subcommand)]
pub enum UserCommand {
    /// Add a person who can log in. Without --password-stdin a password is made up and printed once.
    Add {
        name: String,
        /// May do everything, in every project (and manage people).
        #[arg(long)]
        admin: bool,
        /// Read the password from the first line of standard input.
        #[arg(long)]
        password_stdin: bool,
    },
    /// Print a one-time log-in link for someone (it works once, within ten minutes): a way in without
    /// telling a password, or after one is forgotten.
    Link { name: String },
}

#[derive(Debug, clap::Subcommand)]
pub enum TokenCommand {
    /// Issue an API token for scripts (`Authorization: Bearer …`); it is printed once and stored hashed.
    Add {
        /// The user the token acts as.
        user: String,
        /// What the token is for, e.g. "nightly export"; unique per user.
        name: String,
        /// May change data (default: read only).
        #[arg(long)]
        write: bool,
        /// Days until it expires.
        #[arg(long, default_value_t = 90)]
        days: u32,
        /// Limit it to these projects (repeat; default: every project its user may reach).
        #[arg(long = "project")]
        projects: Vec<String>,
    },
}

/// `base` is where carina serves its pages, for the links printed.
pub async fn user(
    store: &dyn AccountStore,
    command: &UserCommand,
    base: &str,
) -> anyhow::Result<()> {
    let (name, admin, password_stdin) = match command {
        UserCommand::Add {
            name,
            admin,
            password_stdin,
        } => (name, admin, password_stdin),
        UserCommand::Link { name } => {
            let name = UserName::parse(name)?;
            let now = chrono::Utc::now().timestamp_millis();
            let ticket = issue_login_ticket(store, &name, now).await?;
            println!(
                "one-time log-in link for {name} (works once, for {} minutes):",
                TICKET_MS / 60_000
            );
            println!("{base}login.html#ticket={ticket}");
            return Ok(());
        }
    };
    let (password, made_up) = if *password_stdin {
        let mut line = String::new();
        std::io::stdin().lock().read_line(&mut line)?;
        (line.trim_end_matches(['\r', '\n']).to_owned(), false)
    } else {
        (random_text(), true)
    };
    let by = UserName::parse("carina-cli")?;
    let user = add_user(store, name, &password, *admin, &by).await?;
    let role = if user.is_admin { " (admin)" } else { "" };
    println!("added user {}{role}", user.name);
    if made_up {
        println!("password: {password}");
        println!("(shown once: give it to {} by a safe way)", user.name);
    }
    Ok(())
}

pub async fn token(store: &dyn AccountStore, command: &TokenCommand) -> anyhow::Result<()> {
    let TokenCommand::Add {
        user,
        name,
        write,
        days,
        projects,
    } = command;
    let projects = if projects.is_empty() {
        None
    } else {
        Some(
            projects
                .iter()
                .map(|p| ProjectId::parse(p))
                .collect::<Result<Vec<_>, _>>()?,
        )
    };
    let expires_at = chrono::Utc::now().timestamp_millis() + i64::from(*days) * 86_400_000;
    let (secret, token) = issue_token(store, user, name, *write, projects, expires_at).await?;
    let access = if token.can_write {
        "read and write"
    } else {
        "read only"
    };
    println!(
        "token {:?} for {user} ({access}), expires in {days} days:",
        token.name
    );
    println!("{secret}");
    Ok(())
}
